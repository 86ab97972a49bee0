"""``python report.py [HYDRA_OVERRIDES...] [--out DIR]`` (``make report``): the paper's Figures 5–6
and Table 1 with Monte Carlo stability probabilities, and a claims-versus-evidence summary.

Runs ``experiment=fig5``, ``experiment=fig6`` and ``experiment=table1`` (the overrides apply to all
three, e.g. ``train=paper`` or ``eval.n_seeds=20``), after training every missing DDPG seed in
parallel (one thread each), and writes ``DIR`` (default ``outputs/report``): fig5.png, fig6.png, table1.md/.csv,
table1_loss.md/.csv, robustness.png, summary.md/.json, and each experiment's run in ``runs/``.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import platform
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir
from hydra.errors import HydraException
from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException

from rl_vs_aqc.app import run
from rl_vs_aqc.config import EXPERIMENTS, ConfigError, RunConfig, validate
from rl_vs_aqc.envs.build import make_design, make_plants
from rl_vs_aqc.evaluation.grid import make_grid
from rl_vs_aqc.io import write_json
from rl_vs_aqc.report import summary
from rl_vs_aqc.training.policy_cache import get_policies, usable_cores

ROOT = Path(__file__).resolve().parent
ARTEFACTS = {"fig5": ("fig5.png",), "fig6": ("fig6.png",),
             "table1": ("table1.md", "table1.csv", "table1_loss.md", "table1_loss.csv", "robustness.png")}


def compose_experiments(overrides: list[str]) -> dict[str, tuple[RunConfig, dict]]:
    """Each experiment's validated config and its resolved dict (ConfigError on a bad value)."""
    out = {}
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        for name in EXPERIMENTS:
            raw = OmegaConf.to_container(compose("config", overrides=[f"experiment={name}", *overrides]),
                                         resolve=True)
            out[name] = (validate(raw), raw)
    return out


def train_all(cfgs: list[RunConfig], log_dir: Path | None = None) -> list:
    """Every DDPG seed any experiment needs, the missing ones trained in parallel (their curves in
    ``log_dir/seed<S>/train``)."""
    base = cfgs[-1]
    seeds = tuple(dict.fromkeys(s for c in cfgs if "ddpg" in c.controllers for s in c.train_seeds))
    if not seeds:
        return []
    grid = make_grid([base.alpha2[0]], [0.0], [base.t_d[0]], [list(base.x0[0])], 1)
    design = make_design(base, make_plants(base, grid))
    return get_policies(dataclasses.replace(base, ddpg_seeds=seeds), design, seeds, log_dir=log_dir,
                        progress_bar=False)


def _commit(root: Path = ROOT) -> str:
    """The checkout's commit, with ``-dirty`` when tracked files differ from it (the report then
    came from code that no commit holds); ``unknown`` outside a git checkout."""
    try:
        return subprocess.run(["git", "describe", "--always", "--dirty", "--abbrev=7"], cwd=root,
                              capture_output=True, text=True, timeout=10).stdout.strip() or "unknown"
    except OSError:
        return "unknown"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python report.py", description="The paper's Figures 5-6 and Table 1 "
                                 "(with Monte Carlo stability under packet loss) and a claims-vs-evidence "
                                 "summary, into outputs/report/.")
    ap.add_argument("--out", type=Path, default=Path("outputs/report"))
    ap.add_argument("overrides", nargs="*", help="Hydra overrides applied to every experiment")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    try:
        exps = compose_experiments(args.overrides)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except (HydraException, OmegaConfBaseException) as e:  # unknown key, group or option: Hydra's message
        print(f"error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2
    out: Path = args.out
    runs = out / "runs"
    for name in EXPERIMENTS:  # a report is written whole: nothing of an earlier one survives
        shutil.rmtree(runs / name, ignore_errors=True)
        for f in ARTEFACTS[name]:
            (out / f).unlink(missing_ok=True)
    for f in ("summary.md", "summary.json"):
        (out / f).unlink(missing_ok=True)
    entries = train_all([c for c, _ in exps.values()], log_dir=runs / "ddpg_training")
    t_train = time.perf_counter() - t0
    for name, (cfg, raw) in exps.items():
        print(f"== experiment={name}")
        run(cfg, runs / name, raw, progress_bar=False)
        for f in ARTEFACTS[name]:
            if (runs / name / f).is_file():
                shutil.copy2(runs / name / f, out / f)
    meta = {"command": shlex.join(["python", "report.py", *(argv if argv is not None else sys.argv[1:])]),
            "commit": _commit(), "torch": torch.__version__,
            "machine": f"{platform.machine()}, {usable_cores()} cores, {torch.get_num_threads()} torch thread",
            "date": datetime.datetime.now().isoformat(timespec="seconds"),
            "trained": sum(e.trained for e in entries), "cached": sum(not e.trained for e in entries),
            "train_seconds": t_train, "wall_seconds": time.perf_counter() - t0}
    s = summary.build(out, meta)
    write_json(out / "summary.json", s)
    (out / "summary.md").write_text(summary.render(s))
    print(f"report written to {out}/ in {meta['wall_seconds']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
