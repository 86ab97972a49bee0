"""``QuantizedPlantEnv``: a batch of N plants behind the logarithmic quantizer (eq:plant).

Per step k, for every plant: the action u(k) (zero before ``k_on``), the sector level M2(k)
(the controller's index into the level set, ``"m2_index_cmd"``, with its ``"m2_violation"`` flag,
if it gives one, else the env's rule: the trajectory rule of Alg. 2 or a fixed level),
``v = q(u)`` (eq:log_quantizer), its residual ``q_s = v − ½(M1 + M2) u`` (eq:quantizer_decomp),
``applied = η v`` and ``x(k+1) = A x + B applied``. η comes from the ``"eta"`` entry a
:class:`PacketLoss` transform puts into the step's input (1 without one), A and B from
``"plant_A"``/``"plant_B"`` that a :class:`DynamicsSwitch` puts there (the env's own otherwise).

A plant whose state leaves ``x_div`` or turns non-finite is *diverged*: it is terminated, its state
is held at the last value reached (the last finite one if the new one is not), and it takes no
further step, so no NaN spreads into the rest of the batch or into a learner.

With ``max_steps`` the env truncates at k = ``max_steps`` itself (``"truncated"``), which costs two
tensor operations a step where a ``StepCounter`` transform costs two tensordict passes.
The env's state tensors are rebound, never written in place, so its outputs need no copies.
The env runs on the device of ``A`` (every tensor it is given must be there); its x0 draws come from
a CPU generator, so a GPU env draws the CPU env's initial states.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor
from torchrl.data import Binary, Bounded, Composite, Unbounded
from torchrl.envs import EnvBase

from rl_vs_aqc.plant import plant_step
from rl_vs_aqc.quantizer import SectorLevels, choose_level_trajectory, log_quantize, quantizer_residual


class QuantizedPlantEnv(EnvBase):
    """Batched quantized plant. Observation ``"observation"`` = x(k); see the module docstring.

    Args:
        A, B: (N, n, n) and (N, n, m) plant matrices (the nominal ones when a switch follows).
        x0: (N, n) initial states, or ``None`` to draw them uniformly in ``x0_box`` at each reset.
        levels: the admissible sector levels, or ``None`` for no quantizer (v = u).
        level_rule: ``"trajectory"`` (Alg. 2's rule, needs ``P``, ``R``, ``gamma``) or ``"fixed"``
            (``fixed_m2`` throughout); a controller's ``"m2_index_cmd"`` overrides either.
        k_on: first step with the controller on (u(k) = 0 before).
        T_h, psi: the reward's threshold and offset (eq:reward), from ``train.T_h`` and ``train.psi``:
            r = 1/(‖x(k+1)‖ + ψ) while ‖x(k+1)‖ ≤ T_h, else −100 (in either mode).
        mode: ``"train"`` terminates when ‖x(k+1)‖ > ``T_h`` with reward −100 (eq:reward);
            ``"eval"`` terminates only on divergence (‖x‖ ≥ ``x_div`` or non-finite).
        action_bound: if set, the action spec is Bounded(±bound) (for learners); otherwise Unbounded.
        max_steps: if set, ``"truncated"`` (and ``"done"``) at k = ``max_steps`` (the horizon).
    """

    batch_locked = True

    def __init__(self, A: Tensor, B: Tensor, x0: Tensor | None = None, *, T_h: float, psi: float,
                 x0_box: tuple[float, float] = (-2.0, 2.0), levels: SectorLevels | None = None,
                 level_rule: str = "trajectory", fixed_m2: float | None = None,
                 P: Tensor | None = None, R: Tensor | None = None, gamma: float = 0.5,
                 k_on: int = 1, mode: str = "eval", x_div: float = 1e6, action_bound: float | None = None,
                 seed: int = 0, max_steps: int | None = None):
        N, n, m = A.shape[0], A.shape[-1], B.shape[-1]
        dtype, dev = A.dtype, A.device
        super().__init__(batch_size=torch.Size([N]), device=dev)
        if mode not in ("train", "eval"):
            raise ValueError(f"mode must be 'train' or 'eval'; got {mode!r}")
        if level_rule not in ("trajectory", "fixed"):
            raise ValueError(f"level_rule must be 'trajectory' or 'fixed'; got {level_rule!r}")
        if levels is not None and level_rule == "trajectory" and P is None:
            raise ValueError("the trajectory level rule needs P (from the AQC design)")
        self.A, self.B = A, B
        self.x0 = None if x0 is None else x0.to(dtype).expand(N, n).clone()
        self.x0_box = x0_box
        self.levels, self.level_rule, self.gamma = levels, level_rule, gamma
        self.P = None if P is None else P.to(dtype).expand(N, n, n)
        self.R = torch.eye(n, dtype=dtype, device=dev) if R is None else R.to(dtype)
        if levels is not None:
            self._m2_levels = levels.m2.to(dtype)
            if level_rule == "fixed":
                if fixed_m2 is None:
                    raise ValueError("the fixed level rule needs fixed_m2")
                self._fixed_idx = int(torch.argmin((self._m2_levels - fixed_m2).abs()))
        if max_steps is not None and max_steps < 1:
            raise ValueError(f"max_steps must be ≥ 1; got {max_steps}")
        self.k_on, self.mode, self.T_h, self.psi, self.x_div = k_on, mode, T_h, psi, x_div
        self.max_steps = max_steps
        self._x = A.new_zeros(N, n)  # A's dtype, on A's device
        self._k = A.new_zeros(N, 1, dtype=torch.int64)
        self._diverged = A.new_zeros(N, 1, dtype=torch.bool)
        self._gen = torch.Generator().manual_seed(seed)

        f = dict(shape=(N, m), dtype=dtype)
        self.observation_spec = Composite(
            observation=Unbounded(shape=(N, n), dtype=dtype),
            k=Unbounded(shape=(N, 1), dtype=torch.int64),
            ctrl_on=Binary(n=1, shape=(N, 1), dtype=torch.bool),
            v=Unbounded(**f), applied=Unbounded(**f), q_s=Unbounded(**f),
            m2=Unbounded(shape=(N, 1), dtype=dtype),
            level=Unbounded(shape=(N, 1), dtype=torch.int64),
            sector_violation=Binary(n=1, shape=(N, 1), dtype=torch.bool),
            diverged=Binary(n=1, shape=(N, 1), dtype=torch.bool),
            shape=(N,),
        )
        if action_bound is None:
            self.action_spec = Unbounded(shape=(N, m), dtype=dtype)
        else:
            self.action_spec = Bounded(low=-action_bound, high=action_bound, shape=(N, m), dtype=dtype)
        self.reward_spec = Unbounded(shape=(N, 1), dtype=dtype)
        self._flags = ("done", "terminated") + (("truncated",) if max_steps is not None else ())
        self.done_spec = Composite(
            {name: Binary(n=1, shape=(N, 1), dtype=torch.bool) for name in self._flags}, shape=(N,))

    # ------------------------------------------------------------------ helpers
    def _draw_x0(self, count: int) -> Tensor:
        lo, hi = self.x0_box
        u = torch.rand(count, self._x.shape[-1], generator=self._gen, dtype=self._x.dtype)
        return (lo + (hi - lo) * u).to(self._x.device)

    def _obs(self, **info: Tensor) -> TensorDict:
        """The step's output: the current state (the state tensors themselves: they are rebound,
        never written in place) and ``info``, the step's other entries."""
        return TensorDict(
            observation=self._x, k=self._k, ctrl_on=self._k >= self.k_on,
            diverged=self._diverged, **info, batch_size=self.batch_size)

    def _coarsest_info(self) -> dict[str, Tensor]:
        N, m = self.B.shape[0], self.B.shape[-1]
        z = torch.zeros(N, m, dtype=self._x.dtype, device=self._x.device)
        if self.levels is None:
            m2, level = torch.ones_like(z[:, :1]), torch.zeros_like(self._k)
        else:
            m2 = self._m2_levels[0].expand(N, 1).clone()
            level = self.levels.j[0].expand(N, 1).clone()
        return dict(v=z, applied=z.clone(), q_s=z.clone(), m2=m2, level=level,
                    sector_violation=torch.zeros_like(self._diverged))

    # ------------------------------------------------------------------ EnvBase API
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        mask = torch.ones_like(self._diverged[:, 0]) if mask is None else mask.reshape(-1)
        idx = mask.nonzero().squeeze(-1)
        x0 = self.x0[idx] if self.x0 is not None else self._draw_x0(len(idx))
        # new tensors, so the observations handed out before the reset keep their values
        self._x, self._k, self._diverged = self._x.clone(), self._k.clone(), self._diverged.clone()
        self._x[idx] = x0
        self._k[idx] = 0
        self._diverged[idx] = False
        flags = {name: torch.zeros_like(self._diverged) for name in self._flags}
        return self._obs(**self._coarsest_info(), **flags)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        x, k, diverged = self._x, self._k, self._diverged
        A = tensordict.get("plant_A", self.A)
        B = tensordict.get("plant_B", self.B)
        eta = tensordict.get("eta", None)
        a = tensordict.get("action")
        a = a if a.dtype == x.dtype else a.to(x.dtype)
        on = (k >= self.k_on) & ~diverged
        u = torch.where(on & (a == a), a, 0.0)  # off, diverged or NaN (a ≠ a): no command
        if self.levels is None:
            m2, level, v = torch.ones_like(u[..., :1]), torch.zeros_like(k), u
            violation = torch.zeros_like(on)
        else:
            idx = tensordict.get("m2_index_cmd", None)
            if idx is not None:
                flag = tensordict.get("m2_violation", None)
                violation = torch.zeros_like(on) if flag is None else flag & on
            elif self.level_rule == "fixed":
                idx, violation = torch.full_like(k, self._fixed_idx), torch.zeros_like(on)
            else:
                idx, viol = choose_level_trajectory(u, x, self.B, self.P, self.R, self.gamma, self.levels)
                idx, violation = idx.unsqueeze(-1), viol.unsqueeze(-1) & on
            m2, level = self._m2_levels[idx], self.levels.j[idx]
            v = log_quantize(u, m2)
        q_s = quantizer_residual(v, u, m2)
        applied = v if eta is None else v * eta
        x_new = plant_step(A, B, x, applied)

        # ‖x‖ is NaN or inf when x is not finite: those plants diverge and keep their last state
        norm = torch.linalg.vector_norm(x_new, dim=-1, keepdim=True)
        self._x = torch.where(diverged | ~torch.isfinite(norm), x, x_new)
        self._diverged = diverged | ~(norm < self.x_div)
        self._k = k + 1
        beyond = ~(norm <= self.T_h)  # ‖x(k+1)‖ > T_h, or not finite
        terminated = (beyond | self._diverged) if self.mode == "train" else self._diverged.clone()
        flags = {"terminated": terminated, "done": terminated.clone()}
        if self.max_steps is not None:
            flags["truncated"] = self._k >= self.max_steps
            flags["done"] = terminated | flags["truncated"]
        return self._obs(v=v, applied=applied, q_s=q_s, m2=m2, level=level, sector_violation=violation,
                         reward=torch.where(beyond, -100.0, 1.0 / (norm + self.psi)), **flags)

    def _set_seed(self, seed: int | None) -> None:
        self._gen.manual_seed(0 if seed is None else int(seed))
