"""A run's outputs in its directory: ``metrics.json`` (scenario, resolved config, design and its
packet-loss certificate, one record per rollout, a summary per controller; the records in
``records.parquet`` for large runs), ``trajectories.pt`` (a TensorDict indexed like the records) or
its parts, ``tb/`` (TensorBoard) and the console summary."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from torchrl.record.loggers import TensorboardLogger

from rl_vs_aqc.config import AUTO_TRAJECTORIES, RunConfig, run_name
from rl_vs_aqc.file_formats import RECORDS_FILE, TRAJECTORY_PARTS, save_tensordict, write_json, write_records_parquet
from rl_vs_aqc.run.evaluate import Evaluation, certificate
from rl_vs_aqc.run.records import format_table, gc_paused, summarize
from rl_vs_aqc.run.tensorboard_log import write_tensorboard

RECORDS_IN_JSON = 20_000  # larger runs keep their records in records.parquet, not metrics.json


def run_result(cfg: RunConfig, ev: Evaluation, resolved: dict | None) -> dict[str, Any]:
    """What ``metrics.json`` holds of the evaluation ``ev`` (the run's certificates are added to it
    by the pipeline before it is written)."""
    with gc_paused():
        summary = summarize(ev.records)
    result = {
        "scenario": cfg.scenario,
        "config": resolved if resolved is not None else {},
        "design": {"P": ev.design.P[0].tolist(), "K_g": ev.design.K_g[0].tolist(),
                   "A_s": ev.design.A_s[0].tolist(), "eps": float(ev.design.eps[0]),
                   **certificate(cfg, ev.design, ev.plants)},
        "records": ev.records,
        "summary": summary,
    }
    ddpg = [p for p in ev.policies if p["algo"] == "ddpg"]
    if ddpg:
        result["ddpg"] = ddpg[0]
        result["ddpg_policies"] = ddpg
    if ev.policies:
        result["policies"] = ev.policies
    return result


def write_outputs(cfg: RunConfig, ev: Evaluation, result: dict, out_dir: Path, staged: Path,
                  resolved: dict | None) -> TensorboardLogger:
    """``result`` as ``metrics.json`` (records in Parquet beyond ``RECORDS_IN_JSON``), the kept
    trajectories (in memory: ``trajectories.pt``; written chunk by chunk into ``staged``: its parts),
    TensorBoard and the console summary; the open TensorBoard logger (the experiment's figures go
    there too)."""
    records = result["records"]
    with gc_paused():
        if len(records) > RECORDS_IN_JSON:
            write_records_parquet(out_dir / RECORDS_FILE, records)
            write_json(out_dir / "metrics.json", {**result, "records": None, "records_file": RECORDS_FILE})
        else:
            write_json(out_dir / "metrics.json", result)
    if ev.traj is not None:
        save_tensordict(out_dir / "trajectories.pt", ev.traj)
    elif any(staged.iterdir()):
        (out_dir / "trajectories.pt").unlink(missing_ok=True)
        print(f"trajectories of {len(records):,} rollouts written chunk by chunk in float32 under "
              f"{out_dir / TRAJECTORY_PARTS} (rl_vs_aqc.file_formats.read_trajectories reads them)")
    logger = write_tensorboard(out_dir / "tb", run_name(cfg.scenario, cfg.p_bar, cfg.seed),
                               [records[i] for i in ev.trace_rows], ev.traces, result["summary"],
                               cfg.eval.tb_traces)
    if resolved and (resolved.get("eval") or {}).get("trajectories") == "auto" and not cfg.eval.trajectories:
        print(f"trajectories not kept: {len(records):,} rollouts > {AUTO_TRAJECTORIES:,} (eval.trajectories=auto; "
              "eval.trajectories=true keeps them)")
    print(f"scenario {cfg.scenario}: {len(records)} rollouts, horizon {cfg.eval.horizon}, "
          f"seed {cfg.seed}; certified p̄ < {result['design']['max_guaranteed_p_bar']:.4f}")
    for info in ev.policies:
        how = "trained" if info["trained"] else "loaded"
        print(f"{info['algo'].upper()} policy (seed {info['train_seed']}) {how}: {info['policy']} "
              f"({info['frames']} frames, {info['train_seconds']:.0f} s of training)")
    with gc_paused():
        print(format_table(records))
    for c in result.get("certificates", []):
        seed = "" if c["train_seed"] is None else f" seed {c['train_seed']}"
        verdict = (f"certified, ball ‖x‖ ≤ {c['radius']:.3g}" if c["certified"] else
                   "asymptotic only" if c["asymptotic"] else "not certified")
        print(f"certificate {c['controller']}{seed} α2={c['alpha2']:g} "
              f"{'quantized' if c['quantized'] else 'no quantizer'}: {verdict} ({c['reason'][:90]})")
    return logger
