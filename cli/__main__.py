"""``python -m lightspeed.cli``."""

import sys

from .main import main

sys.exit(main())
