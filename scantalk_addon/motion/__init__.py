"""What happens to the network's frames after the network: motion controls (smoothing, offset, blend,
strength), the compact factorisation into K shapes and weights, and the mapping of frames to scene time.

May import: `errors`, `mesh` (regions). Arrays in, arrays out: writing files is `formats`' job.
"""
