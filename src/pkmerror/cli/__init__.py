"""The command line, ``pkmerror COMMAND ...``: one module per command group.

``base`` holds the Typer app, the shared options and helpers, and the kinematics, check,
validate, analyze and emjm commands; every other module registers its commands on that
app when imported below. Adding a command: a new module here, one import line below.
"""
from pkmerror.cli.base import app, main
from pkmerror.cli import allocate  # noqa: F401,E402
from pkmerror.cli import calibrate  # noqa: F401,E402
from pkmerror.cli import error_list  # noqa: F401,E402
from pkmerror.cli import kernel  # noqa: F401,E402
from pkmerror.cli import models  # noqa: F401,E402
from pkmerror.cli import sweep  # noqa: F401,E402
from pkmerror.cli import toolpath  # noqa: F401,E402
from pkmerror.cli import urdf  # noqa: F401,E402

__all__ = ["app", "main"]
