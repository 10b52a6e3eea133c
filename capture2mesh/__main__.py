"""`python -m capture2mesh` = the `capture2mesh` command (used by batch workers)."""

from capture2mesh.cli import main

main()
