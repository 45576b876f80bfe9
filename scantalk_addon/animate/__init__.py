"""The `animate` command: the pipeline's front end on the command line (animate/command.py).

Owns parsing and checking what `animate` is given before any compute, and writing what the pipeline returns;
the work itself is `pipeline.animate` (and, with --rig, the solve of solve/command.py).
May import: every room below `pipeline`, `pipeline` itself, and `console`.
"""
