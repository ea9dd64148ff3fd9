"""``python -m agents.cli`` = ``octscan``."""

import sys

from agents.cli import main

sys.exit(main())
