"""``python -m zform``: the command line (same as the ``zform`` console script)."""

from zform.cli.main import main

main()
