"""Mesh room: reading, geometry, regions and shells of the user's mesh (imports errors and paths only)."""
