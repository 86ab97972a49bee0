"""A learner defined outside the package, in this one file, with its yaml in ``tests/conf/algo/``:
DDPG whose actor and targets learn every ``actor_every`` critic updates ("delayed DDPG", TD3's
delay without its twin critics or smoothing). Nothing in ``rl_vs_aqc`` names it."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from rl_vs_aqc.config import AlgoConfig, ConfigError
from rl_vs_aqc.training.algorithms import ddpg
from rl_vs_aqc.training.stacked import td0_target


@dataclass(frozen=True)
class DelayedDDPGConfig(AlgoConfig):
    actor_every: int  # critic updates per actor (and target) update

    def check(self) -> None:
        super().check()
        if self.actor_every < 1:
            raise ConfigError("algo.actor_every", self.actor_every, "must be an integer ≥ 1")


build = ddpg.build  # DDPG's members: OU exploration, DDPGLoss holding the networks


class Update(ddpg.Update):
    """DDPG's update every ``actor_every`` updates; the critic's alone in between."""

    def __init__(self, agents, cfg):
        super().__init__(agents, cfg)
        self.every = cfg.algo.actor_every

    def update(self, batch, i, streams):
        if i % self.every == 0:
            return super().update(batch, i, streams)
        st = self.stacks
        with torch.no_grad():
            s2 = batch["next_observation"]
            y = td0_target(batch, self.gamma, self._q(st["t_critic"].stacked, s2, self.mu(st["t_actor"].stacked, s2)))
        loss_value = (self._q(st["critic"].stacked, batch["observation"], batch["action"]) - y).pow(2).mean(-1)
        self.critic_opt.zero_grad()
        loss_value.sum().backward()
        self.critic_opt.step()
        return {"loss_value": loss_value.detach()}
