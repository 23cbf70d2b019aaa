"""``python -m imavctl``: the ``imavctl`` command."""

from imavctl.cli.main import app

app(prog_name="imavctl")
