"""The engine as a child process of Blender: the child's entry (`python -m scantalk_addon.worker`), the
parent's side that starts, follows, cancels and cleans up a job (one-shot or on the warm worker), the
Engine Python check, and the checkpoint probe run in a child.

May import: `pipeline` and everything below it. What Blender's process imports from here (`jobs`,
`warm`, `enginepy`, `probe`) stays free of torch, scipy and trimesh.
"""
