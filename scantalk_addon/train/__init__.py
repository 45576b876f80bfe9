"""Training and evaluation (issue 21): the official ScanTalk recipe, on the engine's sparse operators.

Owns the trainable network (official parameter names, autograd, HuBERT's train mode), the data
layouts and their validation, the official losses and metrics, the loop (Adam, checkpoints,
resume, logs) and torch.distributed. May import errors, paths, audio, net, mesh, motion, formats
and pipeline; nothing below imports it. The inference network in net/ is untouched by training.
"""
