"""Meshes in and their geometry: reading PLY/OBJ/OFF with the vertex order kept, the geometry operators
(Laplacian, mass, eigenbasis, gradients) and their disk cache, the proxy for huge scans, and regions.

May import: `errors`, `paths` (where the operator cache lives). Nothing of the network: operators are
plain numpy/scipy arrays that `net` turns into tensors.
"""
