"""Factories: validated config + grid → the plant matrices, the AQC design and the env."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor
from torchrl.envs import Compose, StepCounter, TransformedEnv

from rl_vs_aqc.config import RunConfig
from rl_vs_aqc.design import AQCDesign, design_aqc
from rl_vs_aqc.envs.quantized_plant import QuantizedPlantEnv
from rl_vs_aqc.envs.transforms import DynamicsSwitch, PacketLoss
from rl_vs_aqc.evaluation.grid import Grid
from rl_vs_aqc.plant import second_order
from rl_vs_aqc.quantizer import SectorLevels, sector_levels

DTYPE = torch.float64


@dataclass(frozen=True)
class Plants:
    """Nominal (A, B) and perturbed (A_w, B_w) matrices, each batched over the grid's N plants."""

    A: Tensor
    B: Tensor
    A_w: Tensor
    B_w: Tensor


def make_plants(cfg: RunConfig, grid: Grid) -> Plants:
    N, p = len(grid), cfg.plant
    if p.explicit:
        A = torch.tensor(p.A, dtype=DTYPE)
        B = torch.tensor(p.B, dtype=DTYPE)
        A_w = torch.tensor(p.A_w, dtype=DTYPE) if p.A_w is not None else A
        B_w = torch.tensor(p.B_w, dtype=DTYPE) if p.B_w is not None else B
        return Plants(*(M.expand(N, *M.shape).clone() for M in (A, B, A_w, B_w)))
    A, B = second_order(torch.full((N,), p.alpha1), p.beta1, p.b1, dtype=DTYPE)
    A_w, B_w = second_order(grid.alpha2, p.beta2, p.b2, dtype=DTYPE)
    return Plants(A, B, A_w, B_w)


def make_design(cfg: RunConfig, plants: Plants) -> AQCDesign:
    """The AQC design from the nominal model. Every plant of a grid shares its nominal model, so the
    design is solved once and broadcast."""
    c = cfg.controller
    def mat(v):
        return (None if v is None else torch.tensor(v, dtype=DTYPE))
    return design_aqc(plants.A[:1], plants.B[:1], R=mat(c.R), Q=mat(c.Q), gamma=c.gamma)


def make_levels(cfg: RunConfig) -> SectorLevels:
    q = cfg.quantizer
    return sector_levels(q.a_hat, q.mu, q.m_phi, int(q.j_min), dtype=DTYPE)


def make_env(cfg: RunConfig, grid: Grid, plants: Plants, design: AQCDesign, controller: str,
             *, mode: str = "eval", action_bound: float | None = None) -> TransformedEnv:
    """The evaluation env of one controller: quantizer (none for AC), packet loss with per-plant p̄
    and channel streams, the switch at t_d, and the horizon as truncation."""
    q = cfg.quantizer
    quantized = controller != "ac"
    rule = "fixed" if q.rule == "fixed" else "trajectory"
    base = QuantizedPlantEnv(
        plants.A, plants.B, grid.x0, levels=make_levels(cfg) if quantized else None,
        level_rule=rule, fixed_m2=q.fixed_m2, P=design.P, R=design.R, gamma=design.gamma,
        k_on=cfg.controller.k_on, mode=mode, x_div=cfg.eval.x_div, action_bound=action_bound,
        seed=cfg.seed)
    loss = PacketLoss(grid.p_bar, grid.seed, model=cfg.channel.model,
                      burst_len=cfg.channel.burst_len, seed=cfg.seed)
    switch = DynamicsSwitch(plants.A_w, plants.B_w, grid.t_d, plants.A, plants.B)
    return TransformedEnv(base, Compose(loss, switch, StepCounter(max_steps=cfg.eval.horizon)))
