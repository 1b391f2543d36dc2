"""``python -m tunebench``: the command line without the installed entry point."""

from tunebench.cli import app

app(prog_name="tunebench")
