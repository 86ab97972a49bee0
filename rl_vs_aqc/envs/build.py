"""Factories: validated config + grid → the plant matrices, the AQC design and the env."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from tensordict.nn import TensorDictModuleBase
from torch import Tensor
from torchrl.envs import CatFrames, Compose, InitTracker, StepCounter, Transform, TransformedEnv

from rl_vs_aqc.config import RunConfig
from rl_vs_aqc.controllers.recurrent import memory_primer
from rl_vs_aqc.design import AQCDesign, design_aqc
from rl_vs_aqc.devices import moved
from rl_vs_aqc.envs.quantized_plant import QuantizedPlantEnv
from rl_vs_aqc.envs.residual import ResidualPrior
from rl_vs_aqc.envs.transforms import LEARNER_OBS, DynamicsSwitch, EpisodeConditions, LearnerObservation, PacketLoss
from rl_vs_aqc.evaluation.grid import Grid, make_grid
from rl_vs_aqc.plant import second_order
from rl_vs_aqc.quantizer import SectorLevels, sector_levels

DTYPE = torch.float64
Prior = Callable[[Tensor], TensorDictModuleBase]  # input matrices B (N, n, m) → the prior controller of those plants


@dataclass(frozen=True)
class Plants:
    """Nominal (A, B) and perturbed (A_w, B_w) matrices, each batched over the grid's N plants."""

    A: Tensor
    B: Tensor
    A_w: Tensor
    B_w: Tensor

    def subset(self, idx: Tensor) -> Plants:
        return Plants(self.A[idx], self.B[idx], self.A_w[idx], self.B_w[idx])


def nominal_plant(cfg: RunConfig, N: int, dtype: torch.dtype = DTYPE) -> tuple[Tensor, Tensor]:
    """N copies of the nominal (A, B)."""
    p = cfg.plant
    if p.explicit:
        A, B = torch.tensor(p.A, dtype=dtype), torch.tensor(p.B, dtype=dtype)
    else:
        A, B = second_order(p.alpha1, p.beta1, p.b1, dtype=dtype)
    return A.expand(N, *A.shape).clone(), B.expand(N, *B.shape).clone()


def make_plants(cfg: RunConfig, grid: Grid) -> Plants:
    N, p = len(grid), cfg.plant
    A, B = nominal_plant(cfg, N)
    if p.explicit:
        A_w = torch.tensor(p.A_w, dtype=DTYPE).expand_as(A).clone() if p.A_w is not None else A
        B_w = torch.tensor(p.B_w, dtype=DTYPE).expand_as(B).clone() if p.B_w is not None else B
        return Plants(A, B, A_w, B_w)
    A_w, B_w = second_order(grid.alpha2, p.beta2, p.b2, dtype=DTYPE)
    return Plants(A, B, A_w, B_w)


def make_design(cfg: RunConfig, plants: Plants) -> AQCDesign:
    """The AQC design from the nominal model. Every plant of a grid shares its nominal model, so the
    design is solved once and broadcast."""
    c = cfg.controller
    def mat(v):
        return (None if v is None else torch.tensor(v, dtype=DTYPE))
    return design_aqc(plants.A[:1], plants.B[:1], R=mat(c.R), Q=mat(c.Q), gamma=c.gamma)


def nominal_design(cfg: RunConfig) -> AQCDesign:
    """The AQC design of ``cfg``'s nominal plant alone (what a training or K_g needs of it)."""
    grid = make_grid([cfg.alpha2[0]], [0.0], [cfg.t_d[0]], [list(cfg.x0[0])], 1)
    return make_design(cfg, make_plants(cfg, grid))


def make_levels(cfg: RunConfig, dtype: torch.dtype = DTYPE) -> SectorLevels:
    q = cfg.quantizer
    return sector_levels(q.a_hat, q.mu, q.m_phi, int(q.j_min), dtype=dtype)


def fixed_level(cfg: RunConfig, levels: SectorLevels) -> int | None:
    """With ``quantizer.rule=fixed``, the index of the level nearest ``quantizer.fixed_m2`` (the
    AQC ablation that holds M2); ``None`` otherwise."""
    q = cfg.quantizer
    return int(torch.argmin((levels.m2 - q.fixed_m2).abs())) if q.rule == "fixed" else None


def make_env(cfg: RunConfig, grid: Grid, plants: Plants, design: AQCDesign, controller: str,
             *, mode: str = "eval", prior: Prior | None = None) -> TransformedEnv:
    """The evaluation env of one controller: quantizer (none for AC), packet loss with per-plant p̄
    and channel streams, the switch at t_d, and the horizon as the env's own truncation (a
    ``StepCounter`` would cost two more tensordict passes a step). The reward is eq:reward with
    ``train.T_h`` and ``train.psi`` (the verdicts do not read it). A learner's action space is
    bounded by ``train.u_max``; it observes :func:`learner_observation`; a residual learner's
    (``algo.residual``) acts through :class:`ResidualPrior` with ``prior(B)``, the prior controller
    for the plants of input matrices B (:func:`rl_vs_aqc.training.prior.residual_prior`), its action
    bounded by ``algo.residual_bound``. It runs on ``cfg.device``."""
    q, dev = cfg.quantizer, torch.device(cfg.device)
    grid, plants, design = moved(grid, dev), moved(plants, dev), moved(design, dev)
    quantized = controller != "ac" and q.enabled
    rule = "fixed" if q.rule == "fixed" else "trajectory"
    base = QuantizedPlantEnv(
        plants.A, plants.B, grid.x0, levels=moved(make_levels(cfg), dev) if quantized else None,
        level_rule=rule, fixed_m2=q.fixed_m2, P=design.P, R=design.R, gamma=design.gamma,
        k_on=cfg.controller.k_on, mode=mode, x_div=cfg.eval.x_div, T_h=cfg.train.T_h, psi=cfg.train.psi,
        action_bound=cfg.train.u_max if cfg.trains(controller) else None, seed=cfg.seed,
        max_steps=cfg.eval.horizon)
    loss = PacketLoss(grid.p_bar, grid.seed, model=cfg.channel.model,
                      burst_len=cfg.channel.burst_len, seed=cfg.seed)
    switch = DynamicsSwitch(plants.A_w, plants.B_w, grid.t_d, plants.A, plants.B)
    extra = learner_observation(cfg) + residual(cfg, prior, base.B) if cfg.trains(controller) else []
    return TransformedEnv(base, Compose(loss, switch, *extra))


def residual(cfg: RunConfig, prior: Prior | None, B: Tensor) -> list[Transform]:
    """A residual learner's :class:`ResidualPrior` (``algo.residual``) around ``prior(B)`` for the
    plants of input matrices ``B``; none otherwise."""
    if not cfg.algo.residual:
        return []
    if prior is None:
        raise ValueError(f"algo.residual={cfg.algo.residual}: the learner's env needs its prior controller")
    return [ResidualPrior(prior(B), cfg.algo.residual_bound)]


def learner_observation(cfg: RunConfig) -> list[Transform]:
    """The transforms of the learner's ``"learner_obs"``: none when it observes x(k) alone; the frame
    [x(k), η(k−1), (ηv)(k−1)] (:class:`LearnerObservation`) with ``train.observe_ack``; with
    ``algo.history`` = k, the last k frames, oldest first, through TorchRL's ``CatFrames`` (the
    frames before an episode's start are zeros: no state, no packet); with ``algo.recurrent`` the
    frame and the LSTM's state, zero at each reset (:func:`memory_primer`)."""
    k = cfg.learner_frames
    if not k:
        return []
    cat = [CatFrames(N=k, dim=-1, in_keys=[LEARNER_OBS], padding="constant", padding_value=0.0)] if k > 1 else []
    memory = [memory_primer(cfg.algo.recurrent)] if cfg.algo.recurrent else []
    return [LearnerObservation(), *cat, *memory]


def make_train_env(cfg: RunConfig, design: AQCDesign, prior: Prior | None = None) -> TransformedEnv:
    """A learner's training env (SPEC §4): ``train.n_envs`` nominal plants in float32, the quantizer
    with the trajectory rule, x0 uniform in [x0_low, x0_high]ⁿ at each reset; termination when
    ‖x‖ > T_h (eq:reward), truncation at ``train.episode_len``. The controller is on from k = 0, so
    every stored transition is one the commanded action produced. By default (the paper's) no loss,
    no switch, no acknowledgement; ``train.alpha2`` and ``train.p_bar`` draw each episode's switch
    and loss (:class:`EpisodeConditions`), the lost command being what the plant does not get, as in
    evaluation; ``train.observe_ack`` or ``algo.history`` add ``"learner_obs"`` (:func:`learner_observation`);
    ``algo.residual`` acts through :class:`ResidualPrior` with ``prior`` (as in :func:`make_env`). It
    runs on ``cfg.device``."""
    base = training_plants(cfg, design, cfg.train.n_envs)
    return TransformedEnv(base, Compose(*training_conditions(cfg, base, prior), *episode_transforms(cfg)))


def training_plants(cfg: RunConfig, design: AQCDesign, N: int, x0: Tensor | None = None) -> QuantizedPlantEnv:
    """``N`` nominal training plants (float32, on ``cfg.device``): x0 uniform in the training box at
    each reset, drawn with ``cfg.seed``, or the rows of ``x0`` (N, n) as they are at the reset."""
    t, q, dev = cfg.train, cfg.quantizer, torch.device(cfg.device)
    f32 = torch.float32
    A, B = (M.to(dev) for M in nominal_plant(cfg, N, f32))
    return QuantizedPlantEnv(
        A, B, x0, x0_box=(t.x0_low, t.x0_high), levels=moved(make_levels(cfg, f32), dev),
        level_rule="fixed" if q.rule == "fixed" else "trajectory", fixed_m2=q.fixed_m2,
        P=design.P.to(dev, f32), R=design.R.to(dev, f32), gamma=design.gamma, k_on=0, mode="train",
        T_h=t.T_h, psi=t.psi, x_div=cfg.eval.x_div, action_bound=t.u_max, seed=cfg.seed)


def episode_transforms(cfg: RunConfig) -> list:
    """The training episodes' step count, truncated at ``train.episode_len``, and start flag."""
    return [StepCounter(max_steps=cfg.train.episode_len), InitTracker()]


def training_conditions(cfg: RunConfig, base: QuantizedPlantEnv, prior: Prior | None = None) -> list:
    """The transforms of ``train.alpha2``, ``train.p_bar``, ``train.observe_ack``, ``algo.history``
    and ``algo.residual`` (none by default) on the training plants ``base``."""
    t, p, A, B = cfg.train, cfg.plant, base.A, base.B
    N, dev = A.shape[0], A.device
    switch = loss = None
    if t.alpha2 is not None:
        _, B_w = second_order(torch.ones(N), p.beta2, p.b2, dtype=A.dtype)
        switch = DynamicsSwitch(A.clone(), B_w.to(dev), torch.full((N,), 1 << 62, device=dev), A, B)
    if t.p_bar is not None:
        loss = PacketLoss(torch.zeros(N, device=dev), model=cfg.channel.model, burst_len=cfg.channel.burst_len,
                          seed=cfg.seed)
    out = []
    if switch is not None or loss is not None:
        out.append(EpisodeConditions(base._gen, alpha2=t.alpha2, plant=(p.beta2, p.b2), switch=switch,
                                     p_bar=t.p_bar, loss=loss))
    out += [x for x in (loss, switch) if x is not None] + learner_observation(cfg)
    return out + residual(cfg, prior, base.B)
