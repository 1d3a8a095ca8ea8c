"""``python -m moldsim ARGS``: the ``moldsim`` command."""

from moldsim.cli import main

main()
