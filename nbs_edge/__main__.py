"""`python -m nbs_edge` = the `nbs-edge` command."""

from nbs_edge.cli.app import main

main()
