"""Summarize a finished ``mutmut run`` (``make mutation``): the score, and every surviving mutant
checked against the documented equivalent ones (docs/reliability.md, §Mutation testing).

Exit 1 when fewer than 90 % of the mutants are killed or a survivor is not documented.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TARGET = 0.90


def main() -> int:
    stats = json.loads((ROOT / "mutants" / "mutmut-cicd-stats.json").read_text())
    out = subprocess.run([sys.executable, "-m", "mutmut", "results"], cwd=ROOT, capture_output=True,
                         text=True, check=True).stdout
    survivors = sorted(m for m, status in re.findall(r"^\s*(\S+): (\S+)$", out, re.M) if status == "survived")
    documented = set(re.findall(r"`(rl_vs_aqc\.\S+__mutmut_\d+)`", (ROOT / "docs" / "reliability.md").read_text()))
    score = stats["killed"] / stats["total"]
    print(f"mutmut: {stats['killed']} of {stats['total']} mutants killed ({score:.1%}), "
          f"{stats['survived']} survived, {stats['timeout']} timed out, {stats['no_tests']} without tests")
    undocumented = [m for m in survivors if m not in documented]
    for m in survivors:
        print(f"  survived: {m}{'' if m in documented else '   <- not documented as equivalent'}")
    if score < TARGET or undocumented:
        print(f"FAIL: need ≥ {TARGET:.0%} killed and every survivor documented in docs/reliability.md")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
