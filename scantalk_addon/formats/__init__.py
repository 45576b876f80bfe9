"""Files out (and the caches read back): .npy, .pc2, PLY folders, streamed frame writers, the compact
.glb/.npz, all written to a temporary name and renamed.

May import: `errors`, `motion` (the compact animation it writes).
"""
