# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # rl_vs_aqc quickstart
#
# Your own controller beside the Adaptive Quantized Controller (AQC), on the paper's plant behind
# the logarithmic quantizer and a lossy channel, with the switch to a more unstable plant at t_d.
# `examples/quickstart.py` is this notebook's jupytext pair: edit either, `jupytext --sync` the other.

# %%
import gymnasium as gym
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import torch

import rl_vs_aqc
import rl_vs_aqc.gymnasium_tasks  # noqa: F401  (registers the Gymnasium tasks)
from rl_vs_aqc.config.compose import compose_config
from rl_vs_aqc.envs.build import nominal_design

# %% [markdown]
# ## 1. A policy of your own, evaluated beside AQC
#
# Any callable `u = policy(x)` (x: the true states, (N, n), float64) joins the grid as a controller
# of its own, through the same quantizer (Alg. 2's trajectory rule), channel and switch as AQC, on
# the same channel seeds. Here: the AQC design's own gain K_g (Theorem 1), held fixed.

# %%
grid = ["p_bar=[0,0.2,0.4,0.6]", "alpha2=[2]", "t_d=[10]", "eval.n_seeds=20", "eval.horizon=150"]
cfg, _ = compose_config(grid)
K_g = nominal_design(cfg).K_g[0]  # (m, n)


def fixed_gain(x: torch.Tensor) -> torch.Tensor:
    return x @ K_g.T


records = rl_vs_aqc.evaluate(grid, policy=fixed_gain, name="fixed_K_g")
df = pd.DataFrame(records)
df[["controller", "p_bar", "t_d", "x0", "channel_seed", "stable", "peak_norm", "iae"]].head()

# %% [markdown]
# ## 2. P(✓) against the loss rate
#
# A trial is one channel seed; it succeeds when the controller is stable from every x0 and t_d of
# the grid (the paper's Table 1 ✓).

# %%
trials = df.groupby(["controller", "p_bar", "channel_seed"])["stable"].all()
p_check = trials.groupby(["controller", "p_bar"]).mean().unstack("controller")
p_check

# %%
fig, ax = plt.subplots(figsize=(5, 3.2))
for controller in p_check.columns:
    ax.plot(p_check.index, p_check[controller], marker="o", label=controller)
ax.set_xlabel("p̄ (packet-loss rate)")
ax.set_ylabel("P(✓)")
ax.set_ylim(-0.05, 1.05)
ax.legend()
fig.tight_layout()

# %% [markdown]
# ## 3. The same plant as a Gymnasium env
#
# `rl_vs_aqc/QuantizedPlantEvalLossSwitch-v0`: loss p̄ = 0.3, the switch to α2 = 2 at t_d = 10, for
# any RL library; the observation is x(k), the action the commanded input.

# %%
env = gym.make("rl_vs_aqc/QuantizedPlantEvalLossSwitch-v0")
obs, info = env.reset(seed=0, options={"x0": [1.0, -1.0]})
peak = np.linalg.norm(obs)
for _ in range(150):
    action = fixed_gain(torch.as_tensor(obs, dtype=torch.float64)[None])[0].numpy()
    obs, reward, terminated, truncated, info = env.step(action)
    peak = max(peak, np.linalg.norm(obs))
    if terminated or truncated:
        break
print(f"peak ‖x‖ = {peak:.3g}, final ‖x‖ = {np.linalg.norm(obs):.3g}")
