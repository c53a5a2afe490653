"""``python -m bmppc_control paper --out DIR``."""

import sys

from .paper.cli import main

sys.exit(main())
