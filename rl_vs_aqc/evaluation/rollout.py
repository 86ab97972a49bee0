"""One rollout loop for every controller: ``policy(td)``, ``env.step(td)``, step_mdp, writing
only the kept entries into preallocated tensors (much cheaper than ``env.rollout``'s stacking
of every step's whole tensordict at large batch). step_mdp is the env's own precomputed one
(``env._step_mdp``, what ``env.rollout`` uses: a third of the generic ``step_mdp``'s cost), which
carries the observations, done flags, action and state keys to the next step."""

from __future__ import annotations

from collections.abc import Collection

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase

# recorded per step: name → (where it is read, its key, squeeze the trailing 1)
PER_STEP = {
    "u": ("after_step", "action", False),
    "v": ("next", "v", False),
    "applied": ("next", "applied", False),
    "eta": ("next", "ack", True),
    "m2": ("next", "m2", True),
    "level": ("next", "level", True),
    "sector_violation": ("next", "sector_violation", True),
    "K": ("after_policy", "gain", False),
}
METRIC_KEYS = ("v", "eta", "m2", "sector_violation", "ctrl_on")  # what rollout_metrics reads


@torch.no_grad()
def rollout(env: EnvBase, policy: TensorDictModuleBase, horizon: int,
            keep: Collection[str] | None = None) -> TensorDict:
    """Run every plant of ``env`` for ``horizon`` steps; return a TensorDict of batch (N,) with
    ``x`` (N, H+1, n), ``diverged`` (N, H+1) and, per step, ``u``, ``v``, ``applied`` (N, H, m),
    ``eta``, ``m2``, ``level``, ``sector_violation``, ``ctrl_on`` (N, H) and ``K`` (N, H, m, n) when
    the policy writes a ``"gain"`` (the AQC's K(k), DDPG's local gain ∂μ/∂x). ``keep`` limits the
    per-step entries (``METRIC_KEYS`` is what the metrics need), which saves memory on large grids."""
    keep = set(PER_STEP) | {"ctrl_on"} if keep is None else set(keep)
    td = env.reset()
    step_mdp = env._step_mdp
    N = td.batch_size[0]
    H = horizon
    # time-major buffers: each step writes one contiguous slab; transposed to (N, H, ...) at the end
    bufs: dict[str, torch.Tensor] = {}

    def put(name: str, k: int, value: torch.Tensor | None, squeeze: bool = False, steps: int = H) -> None:
        if value is None:
            return
        value = value.squeeze(-1) if squeeze else value
        if name not in bufs:
            bufs[name] = torch.empty(steps, *value.shape, dtype=value.dtype, device=value.device)
        bufs[name][k] = value

    def read(src: TensorDictBase, key: str) -> torch.Tensor | None:
        return src.get(key, None)

    put("x", 0, td["observation"], steps=H + 1)
    put("diverged", 0, td["diverged"], squeeze=True, steps=H + 1)
    for k in range(H):
        if "ctrl_on" in keep:
            put("ctrl_on", k, td["ctrl_on"], squeeze=True)
        td = policy(td)
        for name, (where, key, sq) in PER_STEP.items():
            if name in keep and where == "after_policy":
                put(name, k, read(td, key), sq)
        td = env.step(td)
        nxt = td["next"]
        put("x", k + 1, nxt["observation"], steps=H + 1)
        put("diverged", k + 1, nxt["diverged"], squeeze=True, steps=H + 1)
        for name, (where, key, sq) in PER_STEP.items():
            if name in keep and where != "after_policy":
                put(name, k, read(nxt if where == "next" else td, key), sq)
        td = step_mdp(td)
    if "eta" in keep and "eta" not in bufs:  # no PacketLoss: every packet arrives
        bufs["eta"] = torch.ones(H, N, dtype=torch.bool, device=td.device)
    return TensorDict({k: v.transpose(0, 1).contiguous() for k, v in bufs.items()}, batch_size=[N])
