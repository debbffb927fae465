"""``python -m lmswarm.cli``."""

import sys

from lmswarm.cli.app import main

sys.exit(main())
