"""``python -m usd_layered_ground``: the same as ``usdlayer``."""

import sys

from .launch import main

sys.exit(main())
