"""``python -m sitl``: the same as ``quad-sitl``."""

import sys

from sitl.cli import main

sys.exit(main())
