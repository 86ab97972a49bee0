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
    resolved = OmegaConf.to_container(cfg, resolve=True)
    try:
        run_cfg = validate(resolved)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
    if run_cfg.experiment == "learners":  # many trainings and runs: the report's driver writes it
        print("error: experiment='learners' runs from the report: python report.py experiment=learners "
              "(make report-learners)", file=sys.stderr)
        sys.exit(2)
    from rl_vs_aqc.pipeline import run  # torchrl, tensordict and the report's imports: ~5 s, after the checks

    hc = HydraConfig.get()
    code = guarded(lambda: run(run_cfg, Path(hc.runtime.output_dir), resolved, overrides=list(hc.overrides.task)))
    if code:
        sys.exit(code)


if __name__ == "__main__":
    main()
