"""``AQCPolicy``: the Adaptive Quantized Controller (Theorem 1, Alg. 1) and AC as a policy module.

At step k, with x(k) = ``"observation"``, the acknowledgement η(k−1) = ``"ack"`` and the
quantizer's residual of the last command q_s(k−1) = ``"q_s"`` (eq:quantizer_decomp, which the env
reports; with u = 2(M1 + M2)⁻¹K x it is q(u) − K x):

1. if the controller was on at k−1:
   ``K(k) = K(k−1) − η(k−1)/(1 + x(k−1)ᵀPx(k−1)) · Q B⁺ [x(k) − A_s x(k−1) − B q_s(k−1)] x(k−1)ᵀ``
   (eq:gain_update); otherwise K(k) = K_0;
2. the coarsest M2(k) with ``R − 2KᵀΔBᵀPBΔK ⪰ γR`` (eq:sector_condition), sent to the env as its
   index ``"m2_index_cmd"``, and ``u(k) = 2(M1 + M2)⁻¹ K(k) x(k)`` (eq:adaptive_control).

AC (``quantized=False``): ``u = v = K x``, ``q_s = 0``. Before ``k_on`` (``"ctrl_on"`` false) u = 0.
The recurrent state (K, x, on) is kept in the tensordict under :data:`STATE_KEYS`, initialised by
the primer of :meth:`make_tensordict_primer`. The policy reads (K(k−1), x(k−1), on(k−1)) and writes
(K(k), x(k), on(k)) over them at the root; the primer copies them into the step's ``"next"`` (a
``TensorDictPrimer`` carries a state key the env did not write) and step_mdp hands them to step
k + 1. Writing them under ``"next"`` as TorchRL's LSTM modules do would work too, but it makes every
``env.step`` merge a preset ``"next"`` twice (0.3 ms, a third of a step at small batch).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor
from torchrl.data import Binary, Composite, Unbounded
from torchrl.envs import TensorDictPrimer

from rl_vs_aqc.design import gain_update, pseudo_inverse
from rl_vs_aqc.quantizer import SectorLevels, choose_level_gain, gain_rule_factors

STATE_KEYS = ("aqc_K", "aqc_x_prev", "aqc_on_prev")


class AQCPolicy(TensorDictModuleBase):
    """AQC (``quantized=True``, needs ``levels``) or AC (``quantized=False``) for N plants.

    Args:
        A_s, B, P: (N, n, n), (N, n, m), (N, n, n) from :func:`rl_vs_aqc.design.design_aqc`.
        Q (m, m), R (n, n), gamma: the design's weights and γ.
        K0: (m, n) initial gain (zeros by default).
        fixed_level: index into ``levels`` to hold M2 constant (an ablation); a step where that
            level is coarser than (eq:sector_condition) allows counts as a sector violation.
    """

    def __init__(self, A_s: Tensor, B: Tensor, P: Tensor, Q: Tensor, R: Tensor, gamma: float,
                 levels: SectorLevels | None = None, K0: Tensor | None = None, quantized: bool = True,
                 fixed_level: int | None = None):
        super().__init__()
        if quantized and levels is None:
            raise ValueError("the quantized AQC needs its sector levels")
        self.n, self.m = B.shape[-2], B.shape[-1]
        self.A_s, self.B, self.P, self.Q, self.R, self.gamma = A_s, B, P, Q, R, gamma
        self.B_pinv = pseudo_inverse(B)
        self.rule_factors = gain_rule_factors(B, P, R)
        self.levels, self.quantized, self.fixed_level = levels, quantized, fixed_level
        self._m2 = None if levels is None else levels.m2.to(B.dtype)
        self.K0 = torch.zeros(self.m, self.n, dtype=B.dtype, device=B.device) if K0 is None else K0.to(B.dtype)
        self.in_keys = ["observation", "ctrl_on", "q_s", *STATE_KEYS]
        self.out_keys = ["action", "gain", *STATE_KEYS]
        if quantized:
            self.out_keys += ["m2_index_cmd", "m2_violation"]

    def make_tensordict_primer(self) -> TensorDictPrimer:
        dt = self.B.dtype
        return TensorDictPrimer(
            Composite(
                aqc_K=Unbounded(shape=(self.m, self.n), dtype=dt),
                aqc_x_prev=Unbounded(shape=(self.n,), dtype=dt),
                aqc_on_prev=Binary(n=1, shape=(1,), dtype=torch.bool),
            ),
            default_value=0.0,
            expand_specs=True,
        )

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        x = tensordict.get("observation").to(self.B.dtype)
        on_prev = tensordict.get("aqc_on_prev")
        ack = tensordict.get("ack", None)
        eta = on_prev if ack is None else ack & on_prev
        q_s = tensordict.get("q_s", None)
        q_s = torch.zeros_like(x[..., : self.m]) if q_s is None else q_s
        K_prev = torch.where(on_prev[..., None], tensordict.get("aqc_K"), self.K0)
        # with η = 0 (lost, or off at k − 1) the update term is exactly zero: K = K_prev
        K = gain_update(K_prev, tensordict.get("aqc_x_prev"), x, q_s, eta, self.A_s, self.B, self.P,
                        self.Q, self.B_pinv)
        on = tensordict.get("ctrl_on")
        Kx = (K @ x.unsqueeze(-1)).squeeze(-1)
        if self.quantized:
            idx, violation = choose_level_gain(K, self.B, self.P, self.R, self.gamma, self.levels,
                                               self.rule_factors)
            if self.fixed_level is not None:
                violation = violation | (idx > self.fixed_level)
                idx = torch.full_like(idx, self.fixed_level)
            u = 2.0 / (1.0 + self._m2[idx].unsqueeze(-1)) * Kx
            tensordict.set("m2_index_cmd", idx.unsqueeze(-1))
            tensordict.set("m2_violation", violation.unsqueeze(-1) & on)
        else:
            u = Kx
        tensordict.set("action", torch.where(on, u, 0.0))
        tensordict.set("gain", K)
        tensordict.set("aqc_K", K)  # the state for step k + 1 (see the module docstring)
        tensordict.set("aqc_x_prev", x)
        tensordict.set("aqc_on_prev", on)
        return tensordict
