"""The network's space and how a mesh gets into it: the automatic head fit, similarities, the closed-mouth
check, the training space as an Empty in a scene, and the preview camera placed in that space.

May import: `errors`, `mesh`. Pure numpy (Blender's own process runs `fit_head` for Show Alignment, so
nothing here may pull in torch).
"""
