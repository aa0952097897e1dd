"""The same analysis on another machine: the built-in 3-PRS spindle head, or your own file.

    python examples/custom_machine.py [path/to/model.toml]
"""
import sys

import pkmerror as pe
from pkmerror.analysis.study import run_study
from pkmerror.analysis.report import write_report

m = pe.load_model(sys.argv[1] if len(sys.argv) > 1 else "prs3")
print(m)
study = run_study(m, n_samples=256, monte_carlo=50, validate_poses=5)
out = write_report(study, f"out/{m.name}", command=" ".join(["python"] + sys.argv))
print("report:", out / "report.html")
