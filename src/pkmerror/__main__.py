"""``python -m pkmerror``: the same command line as ``pkmerror``."""
from .cli import app

app(prog_name="pkmerror")
