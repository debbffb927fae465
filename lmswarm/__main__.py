"""``python -m lmswarm``: the ``lmswarm`` command (:mod:`lmswarm.cli`)."""

import sys

from lmswarm.cli.app import main

sys.exit(main())
