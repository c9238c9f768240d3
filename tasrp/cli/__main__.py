"""`python -m tasrp.cli`: the `tasrp` command (the workers' subprocesses start it so)."""

from tasrp.cli import app

app()
