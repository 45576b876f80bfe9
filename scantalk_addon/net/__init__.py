"""The network: ScanTalk's model (DiffusionNet encoder/decoder, HuBERT, BiLSTM), its speaking styles, and
reading and inspecting checkpoints in the official format.

Owns everything that knows the weights. May import: `errors`. Never a mesh file, a cache or a
Blender concept: it takes arrays and spectral operators and gives displacements.
"""
