"""Copy the headline numbers of a report (summary.md) into README.md between its markers.

    pkmerror analyze pkmt5 --out out/pkmt5          # what `make demo` runs
    python scripts/update_readme.py out/pkmt5/summary.md

Every number of the README's results section thus comes from that command; the block's
first line ("Produced by `...`") names it, and a summary without that line is refused.
"""
import sys
from pathlib import Path

BEGIN, END = "<!-- results:begin -->", "<!-- results:end -->"
src = sys.argv[1] if len(sys.argv) > 1 else "out/pkmt5/summary.md"
summary = Path(src).read_text()
if not summary.startswith("Produced by `pkmerror analyze "):
    sys.exit(f"{src}: not a summary.md of `pkmerror analyze` (its first line names the command)")
readme = Path(__file__).resolve().parents[1] / "README.md"
text = readme.read_text()
if BEGIN not in text or END not in text:
    sys.exit(f"README.md lacks the markers {BEGIN} ... {END}")
head, rest = text.split(BEGIN, 1)
_, tail = rest.split(END, 1)
readme.write_text(f"{head}{BEGIN}\n{summary.strip()}\n{END}{tail}")
print(f"README.md results section updated from {src}")
