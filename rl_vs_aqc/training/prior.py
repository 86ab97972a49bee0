"""AQC and AC of a config as policy modules (:class:`rl_vs_aqc.controllers.aqc.AQCPolicy`), for
the plants of given input matrices: the evaluated controllers, and the prior of a residual learner
(``algo.residual=aqc``, :class:`rl_vs_aqc.envs.residual.ResidualPrior`) in its training env, its
keep-best evaluation and the test grid alike."""

from __future__ import annotations

import functools

import torch
from torch import Tensor

from rl_vs_aqc.config import RunConfig
from rl_vs_aqc.controllers.aqc import AQCPolicy
from rl_vs_aqc.design import AQCDesign
from rl_vs_aqc.devices import moved
from rl_vs_aqc.envs.build import Prior, fixed_level, make_levels


def make_aqc_policy(cfg: RunConfig, controller: str, design: AQCDesign, B: Tensor) -> AQCPolicy:
    """AQC (``controller="aqc"``) or AC for the plants of input matrices ``B`` (N, n, m), in B's
    precision, on its device."""
    N, dev, dt = B.shape[0], B.device, B.dtype
    design = moved(design, dev)
    c, q = cfg.controller, cfg.quantizer
    quantized = controller == "aqc" and q.enabled  # without the quantizer AQC's law is AC's
    levels = moved(make_levels(cfg, dt), dev)
    fixed = fixed_level(cfg, levels) if quantized else None

    def expand(M):
        return M.to(dt).expand(N, *M.shape[1:])
    return AQCPolicy(
        expand(design.A_s), B, expand(design.P), design.Q.to(dt), design.R.to(dt), design.gamma,
        levels=levels if quantized else None,
        K0=None if c.K0 is None else torch.tensor(c.K0, dtype=dt, device=dev),
        quantized=quantized, fixed_level=fixed)


def residual_prior(cfg: RunConfig, design: AQCDesign) -> Prior | None:
    """The prior controller of ``cfg``'s residual learner (``algo.residual``; ``None`` without one),
    as :func:`rl_vs_aqc.envs.build.make_env` takes it: the plants' B → AQC for them."""
    if not cfg.algo.residual:
        return None
    return functools.partial(make_aqc_policy, cfg, cfg.algo.residual, design)
