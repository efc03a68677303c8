"""``python -m dsnvo``: runs the command-line interface (:func:`dsnvo.cli.main`) and exits with its code."""

import sys

from dsnvo.cli import main

sys.exit(main())
