"""``python -m taigran.sweep``: see taigran.sweep.cli."""

import sys

from .cli import main_and_release

sys.exit(main_and_release())
