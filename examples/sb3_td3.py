"""Stable-Baselines3's TD3 on our plant, compared with AQC on the same grid and channel seeds.

    pip install -e '.[sb3]'
    python examples/sb3_td3.py --steps 20000 --out outputs/sb3_td3.zip
    python train.py scenario=compare policy=sb3:outputs/sb3_td3.zip   # it joins the run as "sb3"

TD3 trains on ``rl_vs_aqc/QuantizedPlant-v0`` (the paper's training task: the nominal plant, η ≡ 1,
the quantizer with Alg. 2's trajectory rule, episodes of 200 steps from x0 uniform in [−2, 2]²) and
is then evaluated beside AQC on the grid of the overrides (the switch to α2, every t_d, the test x0).
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np
from stable_baselines3 import TD3
from stable_baselines3.common.noise import NormalActionNoise

import rl_vs_aqc
import rl_vs_aqc.gymnasium_tasks  # noqa: F401  (registers the envs)
from rl_vs_aqc.sb3 import load


def main(argv: list[str] | None = None) -> dict[str, int]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=20_000, help="TD3 training steps")
    ap.add_argument("--out", default="outputs/sb3_td3.zip", help="where the model is saved")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("overrides", nargs="*", default=["alpha2=[1.5,2]", "t_d=[10,20,30]"],
                    help="Hydra overrides of the evaluation grid")
    args = ap.parse_args(argv)
    env = gym.make("rl_vs_aqc/QuantizedPlant-v0")  # the training task: episodes of train.episode_len = 200
    noise = NormalActionNoise(np.zeros(1), 3.0 * np.ones(1))  # action units: |u| ≤ 100, stabilizing |u| ≲ 10
    model = TD3("MlpPolicy", env, action_noise=noise, learning_starts=min(1000, args.steps // 2),
                seed=args.seed, verbose=0, device="cpu")
    model.learn(total_timesteps=args.steps)
    model.save(args.out)
    records = rl_vs_aqc.evaluate(args.overrides, policy=load(args.out), name="sb3_td3")
    stable = {c: sum(r["stable"] for r in records if r["controller"] == c) for c in ("aqc", "sb3_td3")}
    n = sum(r["controller"] == "aqc" for r in records)
    print(f"stable rollouts of {n}: " + ", ".join(f"{c} {k}" for c, k in stable.items()))
    return stable


if __name__ == "__main__":
    main()
