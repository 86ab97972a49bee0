"""TensorBoard output of an evaluation run, through torchrl's ``TensorboardLogger``.

Per-step traces (x1…xn, v, K entries, M2, ack) of a readable subset of rollouts under
``trace/<controller>/<label>/<signal>``, and the summary scalars under
``summary/<controller>/<metric>``. Everything is written once, after the rollouts.
"""

from __future__ import annotations

from pathlib import Path

import torch
from tensorboard.compat.proto.summary_pb2 import Summary
from tensordict import TensorDict
from torchrl.record.loggers import TensorboardLogger


def trace_indices(n: int, count: int) -> list[int]:
    """``count`` rollouts spread evenly over ``n`` (all of them when count ≥ n)."""
    if count <= 0 or n == 0:
        return []
    if count >= n:
        return list(range(n))
    return sorted({round(i * (n - 1) / (count - 1)) for i in range(count)} if count > 1 else {0})


def rollout_label(rec: dict) -> str:
    x0 = ",".join(f"{c:g}" for c in rec["x0"])
    a2 = "" if rec["alpha2"] is None else f"a2={rec['alpha2']:g}_"
    ts = "" if rec.get("train_seed") is None else f"_ts={rec['train_seed']}"
    return f"{a2}p={rec['p_bar']:g}_td={rec['t_d']}_x0=[{x0}]_ch={rec['channel_seed']}{ts}"


def log_figures(logger: TensorboardLogger, figures: dict, step: int = 0) -> None:
    """matplotlib figures as TensorBoard images under ``figures/<name>``."""
    for name, fig in figures.items():
        logger.experiment.add_figure(f"figures/{name}", fig, global_step=step, close=False)
    logger.experiment.flush()


def log_hparams(logger: TensorboardLogger, hparams: dict, metrics: dict[str, float | None]) -> None:
    """The run's ``hparams`` (its overrides) and ``metrics`` for TensorBoard's HParams dashboard,
    in the run's own event file (``add_hparams`` would open a second run); each metric also as the
    scalar ``hparams/<name>`` the dashboard reads. Values other than bool, int, float or str are
    logged as their text; None metrics are left out."""
    from torch.utils.tensorboard.summary import hparams as hparams_summaries

    hp = {k: v if isinstance(v, bool | int | float | str) else str(v) for k, v in hparams.items()}
    mets = {f"hparams/{k}": float(v) for k, v in metrics.items() if v is not None}
    for summary in hparams_summaries(hp, mets):
        logger.experiment.file_writer.add_summary(summary)
    for tag, v in mets.items():
        logger.experiment.add_scalar(tag, v, global_step=0)
    logger.experiment.flush()


def write_tensorboard(log_dir: Path, exp_name: str, records: list[dict], traj: TensorDict | None,
                      summary: dict, n_traces: int) -> TensorboardLogger:
    """Write the traces of ``n_traces`` rollouts per controller (``traj`` indexed like ``records``)
    and the summary scalars."""
    logger = TensorboardLogger(exp_name=exp_name, log_dir=str(log_dir))
    by_ctrl: dict[str, list[int]] = {}
    for i, r in enumerate(records):
        by_ctrl.setdefault(r["controller"], []).append(i)
    series: dict[str, list[float]] = {}
    for ctrl, rows in by_ctrl.items():
        for j in trace_indices(len(rows), n_traces if traj is not None else 0):
            i = rows[j]
            tag = f"trace/{ctrl}/{rollout_label(records[i])}"
            one = {f"x{c + 1}": traj["x"][i, :, c] for c in range(traj["x"].shape[-1])}
            for c in range(traj["v"].shape[-1]):
                one[f"v{c + 1}"] = traj["v"][i, :, c]
            if "K" in traj.keys():
                K = traj["K"][i].flatten(1)
                one.update({f"K{c + 1}": K[:, c] for c in range(K.shape[1])})
            one["M2"] = traj["m2"][i]
            one["ack"] = traj["eta"][i].to(torch.float64)
            series.update({f"{tag}/{name}": values.tolist() for name, values in one.items()})
    _write_steps(logger, series)
    for ctrl, stats in summary.items():
        for name, val in stats.items():
            if isinstance(val, (int, float)) and val is not None:
                logger.log_scalar(f"summary/{ctrl}/{name}", float(val), step=0)
    logger.experiment.flush()
    return logger


def _write_steps(logger: TensorboardLogger, series: dict[str, list[float]]) -> None:
    """Every series' value at step k in one event per step (what ``add_scalar`` writes value by
    value, an event each: the same tags, values and steps, in a fraction of the time)."""
    length = max((len(v) for v in series.values()), default=0)
    for k in range(length):
        values = [Summary.Value(tag=tag, simple_value=v[k]) for tag, v in series.items() if k < len(v)]
        logger.experiment.file_writer.add_summary(Summary(value=values), global_step=k)
