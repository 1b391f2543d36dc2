"""``python -m tunebench``: the same commands as the ``tunebench`` script."""

from tunebench.cli import app

app(prog_name="tunebench")
