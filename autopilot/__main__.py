"""``python -m autopilot``: the same as ``quad-autopilot``."""

import sys

from autopilot.cli import main

sys.exit(main())
