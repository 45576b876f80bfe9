"""The rig solve: ScanTalk's per-vertex motion turned into weights of the character's own shape keys.

Owns the ARKit-52 names and their conventions (names.py), the whole-clip bounded solve (solver.py) and
the weight exports game engines read (Live Link Face CSV, JSON). May import errors, mesh, motion and
formats; never the network, never bpy. Holds no imports itself, so importing names.py stays light.
"""
