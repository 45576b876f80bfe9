"""Auto-rig room: ARKit expression keys made for any head mesh on its own topology (issue 25).

The ICT Face Model's skin and 51 expressions (data/ict_template.npz, MIT: data/LICENSE-ICT-FaceKit) are
placed on the mesh by the head fit, registered onto its skin by a non-rigid ICP, and each expression is
carried to the mesh's own vertices; eyeballs turn, lower teeth follow the jaw (docs/auto-rig.md).
numpy, scipy and libigl only (no torch): the worker runs it. May import errors, paths, mesh, align, motion
and solve.
"""
