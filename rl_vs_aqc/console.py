"""``rl-vs-aqc``, the console command (``pyproject.toml``'s ``[project.scripts]``):

    rl-vs-aqc train [OVERRIDES…]      the Hydra app of ``python train.py`` (``-m`` sweeps too)
    rl-vs-aqc report [OVERRIDES…]     ``python report.py``
    rl-vs-aqc aggregate DIR [OPTIONS] ``python -m rl_vs_aqc.aggregate``

``train`` and ``report`` run the very scripts of the checkout (``train.py``, ``report.py`` beside
``conf/``), so the command and the scripts cannot drift apart.
"""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
USAGE = "usage: rl-vs-aqc {train,report,aggregate} [ARGS…] (rl-vs-aqc COMMAND --help for its own)"


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else list(argv)
    if not args or args[0] in ("-h", "--help"):
        print(USAGE)
        return 0 if args else 2
    command, rest = args[0], args[1:]
    if command == "aggregate":
        from rl_vs_aqc.aggregate import main as aggregate

        return aggregate(rest)
    if command not in ("train", "report"):
        print(f"error: unknown command {command!r}; {USAGE}", file=sys.stderr)
        return 2
    script = ROOT / f"{command}.py"
    if not script.is_file():
        print(f"error: {script} not found: rl-vs-aqc {command} runs the checkout's {command}.py "
              "(install the package editable, pip install -e .)", file=sys.stderr)
        return 2
    sys.argv = [str(script), *rest]
    try:
        runpy.run_path(str(script), run_name="__main__")
    except SystemExit as e:  # the scripts end with sys.exit(code); Hydra with its own
        return e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
