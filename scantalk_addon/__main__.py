"""`python -m scantalk_addon ...`: the command line (see cli.py)."""

import sys

from .cli import main

sys.exit(main())
