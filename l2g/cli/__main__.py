"""`python -m l2g.cli`: the `l2g-exp` command, for launchers that start a module (torchrun)."""

from l2g.cli import app

app(prog_name="l2g-exp")
