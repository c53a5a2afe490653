"""``python -m bmppc_control paper --out DIR``."""

import sys

from .cli import main

sys.exit(main())
