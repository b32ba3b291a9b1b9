"""The ``nbs-edge`` command line (typer): one module per command group."""
