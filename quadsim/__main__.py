"""``python -m quadsim`` = ``quad-sim``."""

import sys

from quadsim.cli import main

sys.exit(main())
