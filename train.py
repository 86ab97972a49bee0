"""Entry point: ``python train.py scenario=aqc_loss p_bar=0.3`` (Hydra; ``-m`` for sweeps)."""

from __future__ import annotations

import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from rl_vs_aqc.cli import guarded
from rl_vs_aqc.config import ConfigError, validate


@hydra.main(version_base="1.3", config_path="conf", config_name="config")
def main(cfg: DictConfig) -> None:
    code = guarded(lambda: start(cfg))  # an interrupt from here on is one line, even while importing
    if code:
        sys.exit(code)


def start(cfg: DictConfig) -> int:
    """Check the config (exit 2 on a bad value), then import the pipeline (the env path, the training,
    the report: a bad value is answered without them, 7 s from the shell against 9 s) and run it."""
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
    from rl_vs_aqc.pipeline import run

    hc = HydraConfig.get()
    run(run_cfg, Path(hc.runtime.output_dir), resolved, overrides=list(hc.overrides.task))
    return 0


if __name__ == "__main__":
    main()
