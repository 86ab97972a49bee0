"""What ``experiment=fig5|fig6|table1`` writes beside a run's metrics: the figure or the tables,
also logged to the run's TensorBoard as images.

- fig5: ``fig5.png``; and the same controllers on the nominal plant (no switch) in ``nominal/``,
  the run the summary's settling-time and overshoot comparison reads.
- fig6: ``fig6.png``.
- table1: ``table1.md``/``.csv`` (η ≡ 1), ``table1_loss.md``/``.csv`` (p̄ > 0), ``robustness.png``.
- sensitivity: ``sensitivity.csv``/``.md``/``.json``/``.png`` (:mod:`rl_vs_aqc.report.sensitivity`).
- tune: ``tune.json``, the trial's validation objective and its cells (:mod:`rl_vs_aqc.report.tune`).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import matplotlib.pyplot as plt
from torchrl.record.loggers import TensorboardLogger

from rl_vs_aqc.config import RunConfig, validate_spec
from rl_vs_aqc.file_formats import atomic_write, write_json, write_text
from rl_vs_aqc.report import figures, stats, tables, tune
from rl_vs_aqc.report import sensitivity as sens
from rl_vs_aqc.run.certify import check_against_simulation, table_rows
from rl_vs_aqc.run.evaluate import evaluate
from rl_vs_aqc.run.tensorboard_log import log_figures
from rl_vs_aqc.training.policy_cache import is_cached


def nominal_config(cfg: RunConfig) -> RunConfig:
    """``cfg`` on the nominal plant throughout: the perturbed plant equals the nominal one."""
    p = cfg.plant
    return dataclasses.replace(cfg, experiment=None, scenario=f"{cfg.scenario}_nominal", plant=p.without_switch(),
                               alpha2=(p.alpha1,), t_d=cfg.t_d[:1], p_bar=(0.0,))


def _save(figs: dict, out_dir: Path, logger: TensorboardLogger | None) -> dict[str, Path]:
    paths = {}
    for name, fig in figs.items():
        paths[name] = out_dir / f"{name}.png"
        with atomic_write(paths[name]) as tmp:
            fig.savefig(tmp, dpi=130, format="png")
    if logger is not None:
        log_figures(logger, figs)
    for fig in figs.values():
        plt.close(fig)
    return paths


def write_table1(records: list[dict], out_dir: Path, logger: TensorboardLogger | None = None,
                 certified_rows: list[str] | None = None) -> dict[str, Path]:
    grid = stats.cells(records)
    out: dict[str, Path] = {}
    p_bars = sorted({k[2] for k in grid})
    if 0.0 in p_bars:
        rows = tables.table1_rows(grid, 0.0)
        tables.write_table1_csv(out_dir / "table1.csv", rows)
        cert = ""
        if certified_rows:
            cert = ("\n\nCertified rows (`certify=true`, rl_vs_aqc/run/certify.py, on A_w(α2) with the controller on "
                    "from k = 0): training seeds whose loop is certified practically stable from a ball about "
                    "0, without (v = u) and with the quantizer (q(u)); AC's Theorem-1 guarantee is asymptotic "
                    "(x → 0 from every x0, no bound on the transient). certificates.json holds every entry.")
        write_text(out_dir / "table1.md",
            "# Table 1: stable for every t_d and x0 with η ≡ 1 (✓/✗), fraction of stable rollouts beside\n\n"
            "RL's ✓ asks it of every DDPG training seed; the row `RL seeds ✓` counts the seeds that alone "
            "would earn it (the paper trained one agent)." + cert + "\n\n" + tables.table1_markdown(grid, 0.0)
            + "".join("\n" + r for r in certified_rows or []) + "\n")
        out.update(table1_md=out_dir / "table1.md", table1_csv=out_dir / "table1.csv")
    lossy = [p for p in p_bars if p > 0]
    if lossy:
        write_text(out_dir / "table1_loss.md",
            "# Table 1 under packet loss: P(✓) = P(stable for every t_d and x0) over channel seeds × DDPG "
            "training seeds, 95 % Wilson interval\n\n" + tables.loss_markdown(grid, lossy))
        tables.write_loss_csv(out_dir / "table1_loss.csv", grid)
        out.update(table1_loss_md=out_dir / "table1_loss.md", table1_loss_csv=out_dir / "table1_loss.csv")
    out.update(_save({"robustness": figures.robustness(grid)}, out_dir, logger))
    return out


def write_sensitivity(cfg: RunConfig, ev, out_dir: Path, spec_raw: dict | None,
                      logger: TensorboardLogger | None = None) -> dict[str, Path]:
    """The sensitivity sweep's files; ``ev`` (the run's own evaluation, the default setting) must give
    the default row (checked here, so a drift between the shortcut and the env path cannot pass)."""
    import pandas as pd

    t0 = time.perf_counter()
    spec = validate_spec(spec_raw, cfg.t_d)
    rows = sens.sweep(cfg, spec, evaluate)
    rl = sens.rl_rows(cfg, evaluate, is_cached)
    seconds = time.perf_counter() - t0
    default = next((r for r in rows if r["default"]), None)
    if default is not None:  # the run's own records at the default setting
        own = stats.cells(ev.records)
        for c in sens.CONTROLLERS:
            mine = "".join("✓" if own[(c, a, 0.0)].check else "✗" for a in cfg.alpha2)
            if mine != default[f"{c}_row"]:
                raise RuntimeError(f"sensitivity: the default setting's {c} row {default[f'{c}_row']} differs from "
                                   f"the run's own {mine}")
    out = {"sensitivity_csv": out_dir / "sensitivity.csv", "sensitivity_md": out_dir / "sensitivity.md",
           "sensitivity_json": out_dir / "sensitivity.json"}
    with atomic_write(out["sensitivity_csv"]) as tmp:
        pd.DataFrame(rows).drop(columns=["default"]).assign(default=[r["default"] for r in rows]).to_csv(
            tmp, index=False, float_format="%.6g")
    write_text(out["sensitivity_md"], sens.markdown(rows, rl, spec, cfg, seconds))
    write_json(out["sensitivity_json"], {"implication": sens.implication(rows), "rl": rl, "seconds": seconds,
                                         "spec": dataclasses.asdict(spec)})
    base = default or rows[0]
    out.update(_save({"sensitivity": sens.figure(rows, spec, base)}, out_dir, logger))
    return out


def write_experiment(cfg: RunConfig, ev, out_dir: Path, logger: TensorboardLogger | None = None,
                     resolved: dict | None = None,
                     certificates: list[dict] | None = None, learned: dict | None = None) -> dict[str, Path]:
    """The artefacts of ``cfg.experiment`` from the evaluation ``ev`` (:func:`rl_vs_aqc.run.evaluate.evaluate`);
    ``certificates`` (``certify=true``) are checked against simulations of the ``learned`` actors,
    by (algo, training seed)."""
    out_dir = Path(out_dir)
    ctrls = tuple(c for c in ("aqc", "ddpg", "ac") if c in cfg.controllers)
    if cfg.experiment == "fig5":  # its nominal panel is a run of its own (rl_vs_aqc.pipeline)
        return _save({"fig5": figures.fig5(ev.records, ev.traj["x"], ctrls)}, out_dir, logger)
    if cfg.experiment == "fig6":
        return _save({"fig6": figures.fig6(ev.records, ev.traj["x"], ctrls, tol=cfg.eval.tol,
                                           x_div=cfg.eval.x_div)}, out_dir, logger)
    if cfg.experiment == "table1":
        rows = None
        if certificates:
            check = check_against_simulation(cfg, certificates, learned or {})
            write_json(out_dir / "certificates.json", {"certificates": certificates, "check": check})
            rows = table_rows(certificates, sorted(cfg.alpha2))
        return write_table1(ev.records, out_dir, logger, rows)
    if cfg.experiment == "sensitivity":
        return write_sensitivity(cfg, ev, out_dir, (resolved or {}).get("sensitivity"), logger)
    if cfg.experiment == "tune":
        write_json(out_dir / "tune.json", tune.validation(ev.records))
        return {"tune_json": out_dir / "tune.json"}
    raise ValueError(f"unknown experiment {cfg.experiment!r}")
