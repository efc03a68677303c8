import sys

from dsnvo.cli import main

sys.exit(main())
