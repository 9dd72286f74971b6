"""``python -m usd_layered_ground``: the same as ``usdlayer``."""

import sys

from .cli import main

sys.exit(main())
