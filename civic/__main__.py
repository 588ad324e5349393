"""``python -m civic``: the command line."""

import sys

from civic.cli import main

sys.exit(main())
