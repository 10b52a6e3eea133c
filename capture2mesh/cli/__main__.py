"""`python -m capture2mesh.cli` = the `capture2mesh` command."""

from capture2mesh.cli import main

main()
