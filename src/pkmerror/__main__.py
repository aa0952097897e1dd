"""``python -m pkmerror``: the same command line as ``pkmerror``."""
from pkmerror.cli.base import app

app(prog_name="pkmerror")
