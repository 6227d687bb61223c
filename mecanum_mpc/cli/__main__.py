"""``python -m mecanum_mpc.cli``."""

import sys

from .entry import main

sys.exit(main())
