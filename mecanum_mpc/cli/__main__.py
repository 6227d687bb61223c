"""``python -m mecanum_mpc.cli``."""

import sys

from .main import main

sys.exit(main())
