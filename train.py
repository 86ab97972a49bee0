"""Entry point: ``python train.py scenario=aqc_loss p_bar=0.3`` (Hydra; ``-m`` for sweeps)."""

from __future__ import annotations

import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from rl_vs_aqc.cli import guarded
from rl_vs_aqc.config import ConfigError, validate

TEST_GRIDS = ("table1", "learners")  # what experiment=tune's validation grid must not touch


@hydra.main(version_base="1.3", config_path="conf", config_name="config")
def main(cfg: DictConfig) -> float | None:
    out: dict = {}
    code = guarded(lambda: start(cfg, out))  # an interrupt from here on is one line, even while importing
    if code:
        sys.exit(code)
    return out.get("objective")  # experiment=tune: the validation P(✓) the Optuna sweeper maximizes


def start(cfg: DictConfig, out: dict) -> int:
    """Check the config (exit 2 on a bad value), then import the pipeline (the env path, the training,
    the report: a bad value is answered without them, 7 s from the shell against 9 s) and run it.
    ``experiment=tune`` first checks its validation grid against the test grids, and leaves its
    objective in ``out``."""
    resolved = OmegaConf.to_container(cfg, resolve=True)
    try:
        run_cfg = validate(resolved)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if run_cfg.experiment == "learners":  # many trainings and runs: the report's driver writes it
        print("error: experiment='learners' runs from the report: python report.py experiment=learners "
              "(make report-learners)", file=sys.stderr)
        return 2
    if run_cfg.experiment == "tune":
        from rl_vs_aqc.report.tune import check_disjoint

        try:  # the test grids as the shipped experiments compose them (Hydra's compose, inside this app)
            check_disjoint(run_cfg, {name: validate(OmegaConf.to_container(
                hydra.compose("config", overrides=[f"experiment={name}"]), resolve=True)) for name in TEST_GRIDS})
        except ConfigError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
    from rl_vs_aqc.pipeline import run

    hc = HydraConfig.get()
    result = run(run_cfg, Path(hc.runtime.output_dir), resolved, overrides=list(hc.overrides.task))
    if "tune" in result:
        out["objective"] = result["tune"]["objective"]
    return 0


if __name__ == "__main__":
    main()
