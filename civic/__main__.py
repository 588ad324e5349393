"""``python -m civic``: the command line."""

from civic.cli import main

raise SystemExit(main())
