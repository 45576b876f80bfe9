"""The command line's shared floor: what every command module (`<room>/command.py`) prints and parses alike.

`cli.py` owns the parser tree and the dispatch, and the commands live in their rooms (`align/command.py`,
`solve/command.py`, `animate/command.py`, `batch/command.py`, `train/command.py`). The pieces they share —
the one-line messages on stderr, the stage progress, the option types and option groups used by more than one
command — sit here, one floor below them, because a room may not import `cli` (imports run one way).
May import: `errors`, and lazily `net`, `mesh`, `align` (the option types read their ranges and modes).
"""
