"""One rollout loop for every controller: ``policy(td)``, ``env.step(td)``, ``step_mdp``, writing
only the kept entries into preallocated tensors (much cheaper than ``env.rollout``'s stacking
of every step's whole tensordict at large batch)."""

from __future__ import annotations

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import step_mdp


@torch.no_grad()
def rollout(env: EnvBase, policy: TensorDictModuleBase, horizon: int) -> TensorDict:
    """Run every plant of ``env`` for ``horizon`` steps; return a TensorDict of batch (N,) with
    ``x`` (N, H+1, n) and, per step, ``u``, ``v``, ``applied`` (N, H, m), ``eta``, ``m2``,
    ``level``, ``sector_violation``, ``ctrl_on`` (N, H), ``diverged`` (N, H+1), and ``K``
    (N, H, m, n) when the policy writes a ``"gain"`` (the AQC's K(k), DDPG's local gain ∂μ/∂x)."""
    td = env.reset()
    N, n = td["observation"].shape
    dt = td["observation"].dtype
    m = env.action_spec.shape[-1]
    x = torch.empty(N, horizon + 1, n, dtype=dt)
    rec = {k: torch.empty(N, horizon, m, dtype=dt) for k in ("u", "v", "applied")}
    eta = torch.ones(N, horizon, dtype=torch.bool)
    m2 = torch.empty(N, horizon, dtype=dt)
    level = torch.empty(N, horizon, dtype=torch.int64)
    viol = torch.empty(N, horizon, dtype=torch.bool)
    ctrl_on = torch.empty(N, horizon, dtype=torch.bool)
    div = torch.empty(N, horizon + 1, dtype=torch.bool)
    K = None
    x[:, 0], div[:, 0] = td["observation"], td["diverged"].squeeze(-1)
    for k in range(horizon):
        ctrl_on[:, k] = td["ctrl_on"].squeeze(-1)
        td = policy(td)
        td = env.step(td)
        nxt = td["next"]
        x[:, k + 1] = nxt["observation"]
        div[:, k + 1] = nxt["diverged"].squeeze(-1)
        rec["u"][:, k] = td["action"]
        rec["v"][:, k] = nxt["v"]
        rec["applied"][:, k] = nxt["applied"]
        if "ack" in nxt.keys():
            eta[:, k] = nxt["ack"].squeeze(-1)
        m2[:, k] = nxt["m2"].squeeze(-1)
        level[:, k] = nxt["level"].squeeze(-1)
        viol[:, k] = nxt["sector_violation"].squeeze(-1)
        gain = td.get("gain", None)
        if gain is not None:
            if K is None:
                K = torch.empty(N, horizon, *gain.shape[1:], dtype=dt)
            K[:, k] = gain
        td = step_mdp(td)
    out = TensorDict(x=x, eta=eta, m2=m2, level=level, sector_violation=viol, ctrl_on=ctrl_on,
                     diverged=div,
                     **rec, batch_size=[N])
    if K is not None:
        out["K"] = K
    return out
