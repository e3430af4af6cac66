"""``python -m lightspeed.compiler.service``: run the server (its flags are ``lightspeed serve``'s)."""

import sys

from .server import main

sys.exit(main())
