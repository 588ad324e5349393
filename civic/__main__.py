"""``python -m civic``: the command line."""

from civic.cli import main

main()
