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
    H = horizon
    # time-major buffers: each step writes one contiguous slab; transposed to (N, H, ...) at the end
    x = torch.empty(H + 1, N, n, dtype=dt)
    rec = {k: torch.empty(H, N, m, dtype=dt) for k in ("u", "v", "applied")}
    flags = {k: torch.empty(H, N, dtype=torch.bool) for k in ("sector_violation", "ctrl_on")}
    eta = torch.ones(H, N, dtype=torch.bool)
    m2 = torch.empty(H, N, dtype=dt)
    level = torch.empty(H, N, dtype=torch.int64)
    div = torch.empty(H + 1, N, dtype=torch.bool)
    K = None
    x[0], div[0] = td["observation"], td["diverged"].squeeze(-1)
    for k in range(H):
        flags["ctrl_on"][k] = td["ctrl_on"].squeeze(-1)
        td = policy(td)
        td = env.step(td)
        nxt = td["next"]
        x[k + 1] = nxt["observation"]
        div[k + 1] = nxt["diverged"].squeeze(-1)
        rec["u"][k] = td["action"]
        rec["v"][k] = nxt["v"]
        rec["applied"][k] = nxt["applied"]
        ack = nxt.get("ack", None)
        if ack is not None:
            eta[k] = ack.squeeze(-1)
        m2[k] = nxt["m2"].squeeze(-1)
        level[k] = nxt["level"].squeeze(-1)
        flags["sector_violation"][k] = nxt["sector_violation"].squeeze(-1)
        gain = td.get("gain", None)
        if gain is not None:
            if K is None:
                K = torch.empty(H, N, *gain.shape[1:], dtype=dt)
            K[k] = gain
        td = step_mdp(td)
    cols = {"x": x, "eta": eta, "m2": m2, "level": level, "diverged": div, **flags, **rec}
    if K is not None:
        cols["K"] = K
    return TensorDict({k: v.transpose(0, 1).contiguous() for k, v in cols.items()}, batch_size=[N])
