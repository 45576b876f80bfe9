"""`python -m scantalk_addon.worker JOB.json | --serve`: the child process the add-on starts (child.py)."""

import sys

from .child import main

sys.exit(main())
