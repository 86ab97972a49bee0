"""Summarize a finished ``mutmut run`` (``make mutation``): the score of every mutated module and in
all, and every surviving mutant checked against the documented equivalent ones (docs/reliability.md,
§Mutation testing).

Exit 1 when fewer than 90 % of a module's mutants are killed or a survivor is not documented.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TARGET = 0.90


def module_of(mutant: str) -> str:
    """``rl_vs_aqc.envs.transforms`` of ``rl_vs_aqc.envs.transforms.xǁPacketLossǁ_draw__mutmut_3``."""
    return re.split(r"\.xǁ|\.x_", mutant, maxsplit=1)[0]


def main() -> int:
    stats = json.loads((ROOT / "mutants" / "mutmut-cicd-stats.json").read_text())
    out = subprocess.run([sys.executable, "-m", "mutmut", "results", "--all", "true"], cwd=ROOT,
                         capture_output=True, text=True, check=True).stdout
    status = dict(re.findall(r"^\s*(\S+): (.+?)\s*$", out, re.M))
    survivors = sorted(m for m, st in status.items() if st in ("survived", "no tests"))
    documented = set(re.findall(r"`(rl_vs_aqc\.\S+__mutmut_\d+)`", (ROOT / "docs" / "reliability.md").read_text()))
    score = stats["killed"] / stats["total"]
    print(f"mutmut: {stats['killed']} of {stats['total']} mutants killed ({score:.1%}), "
          f"{stats['survived']} survived, {stats['timeout']} timed out, {stats['no_tests']} without tests")
    total, killed = Counter(module_of(m) for m in status), Counter(
        module_of(m) for m, st in status.items() if st in ("killed", "timeout"))
    low = []
    for mod in sorted(total):
        share = killed[mod] / total[mod]
        low += [mod] if share < TARGET else []
        print(f"  {mod:<32} {killed[mod]:>4} of {total[mod]:>4} killed ({share:.1%})")
    undocumented = [m for m in survivors if m not in documented]
    for m in survivors:
        print(f"  {status[m]}: {m}{'' if m in documented else '   <- not documented as equivalent'}")
    if low or undocumented:
        print(f"FAIL: need ≥ {TARGET:.0%} killed in each module and every survivor documented in docs/reliability.md")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
