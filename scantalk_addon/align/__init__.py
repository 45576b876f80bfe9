"""The network's space and how a mesh gets into it: the automatic head fit and the one placement every entry
point uses (head.py), similarities, the closed-mouth check, the training space as an Empty in a scene, and the
preview camera placed in that space.

May import: `errors`, `mesh`. Numpy at import (Blender's own process runs `head.place_head` for Show
Alignment, so nothing here may pull in torch); `place_head` loads scipy through mesh/shells.py when it looks
into a mesh of several shells.
"""
