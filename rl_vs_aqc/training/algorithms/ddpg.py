"""DDPG (SPEC §4, Alg. 2), the paper's learner, from TorchRL's parts: the paper's actor and critic,
Ornstein–Uhlenbeck exploration reset at episode starts (``InitTracker``), ``DDPGLoss`` with TD(0)
targets (bootstrapping on ``("next", "terminated")``: divergence terminates, the horizon
truncates), ``SoftUpdate`` and two Adam optimizers. ``train.update="fast"`` runs the same
mathematics on plain tensors (:class:`~rl_vs_aqc.training.fast_update.FastDDPGUpdate`)."""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.envs import EnvBase
from torchrl.modules import OrnsteinUhlenbeckProcessModule, ValueOperator
from torchrl.objectives import DDPGLoss, SoftUpdate, ValueEstimators

from rl_vs_aqc.config import RunConfig, TrainConfig
from rl_vs_aqc.training.algorithms.base import Agent, dims, make_actor, make_critic, obs_key, target_actor
from rl_vs_aqc.training.fast_update import FastDDPGUpdate


def make_ddpg_agent(t: TrainConfig, n: int, m: int, key: str = "observation"
                    ) -> tuple[TensorDictModule, ValueOperator]:
    """Actor and critic of SPEC §4 as tensordict modules reading ``key``."""
    actor = TensorDictModule(make_actor(t, n, m), in_keys=[key], out_keys=["action"])
    return actor, make_critic(t, n, m, key)


def make_exploration(t: TrainConfig, actor: TensorDictModule, action_spec) -> TensorDictSequential:
    """Actor + OU noise (θ, σ in action units, dt = t_s = 1), its scale decaying linearly to
    ``noise_end`` over ``noise_decay_frames`` (constant when 0)."""
    ou = OrnsteinUhlenbeckProcessModule(
        spec=action_spec.clone(), theta=t.noise_theta, sigma=t.noise_sigma, dt=1.0,
        eps_init=1.0, eps_end=t.noise_end if t.noise_decay_frames else 1.0,
        annealing_num_steps=max(t.noise_decay_frames, 1))
    return TensorDictSequential(actor, ou)


def make_loss_module(t: TrainConfig, actor, critic) -> tuple[DDPGLoss, SoftUpdate]:
    loss = DDPGLoss(actor, critic, loss_function="l2", delay_actor=True, delay_value=True)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=t.gamma)
    return loss, SoftUpdate(loss, tau=t.tau)


def make_optimizers(t: TrainConfig, loss: DDPGLoss) -> tuple[torch.optim.Adam, torch.optim.Adam]:
    actor_opt = torch.optim.Adam(list(loss.actor_network_params.values(True, True)), lr=t.lr_actor, foreach=True)
    critic_opt = torch.optim.Adam(list(loss.value_network_params.values(True, True)), lr=t.lr_critic, foreach=True)
    return actor_opt, critic_opt


def make_updater(t: TrainConfig, loss: DDPGLoss, target: SoftUpdate, actor_opt, critic_opt, key: str = "observation"
                 ) -> Callable[[TensorDictBase], tuple[torch.Tensor, torch.Tensor]]:
    """One DDPG update of a sampled batch → (loss_value, loss_actor). ``train.update="stock"``:
    ``DDPGLoss`` + optimizers + ``SoftUpdate`` as in torchrl's sota DDPG; ``"fast"``: the same
    mathematics on plain tensors (:class:`FastDDPGUpdate`), identical results, about 2× faster."""
    if t.update == "fast":
        return FastDDPGUpdate(loss, actor_opt, critic_opt, t.gamma, t.tau, key=key).update

    def stock(batch: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        out = loss(batch)
        actor_opt.zero_grad()
        critic_opt.zero_grad()
        (out["loss_actor"] + out["loss_value"]).backward()
        actor_opt.step()
        critic_opt.step()
        target.step()
        return out["loss_value"].detach(), out["loss_actor"].detach()
    return stock


def build(cfg: RunConfig, env: EnvBase) -> Agent:
    t, key = cfg.train, obs_key(cfg)
    actor, critic = make_ddpg_agent(t, *dims(cfg, env), key=key)
    exploration = make_exploration(t, actor, env.action_spec)
    loss, target = make_loss_module(t, actor, critic)
    actor_opt, critic_opt = make_optimizers(t, loss)
    step = make_updater(t, loss, target, actor_opt, critic_opt, key=key)

    def update(batch: TensorDictBase, i: int) -> dict[str, torch.Tensor]:
        lv, la = step(batch)
        return {"loss_value": lv, "loss_actor": la}

    return Agent(policy=exploration, loss=loss, update=update, actor=lambda: actor.module,
                 target_actor=target_actor(loss, actor.module),
                 state={"loss": loss, "exploration": exploration, "actor_opt": actor_opt, "critic_opt": critic_opt},
                 step_noise=lambda frames: exploration[-1].step(frames) if t.noise_decay_frames else None,
                 noise_scale=lambda: float(exploration[-1].eps) * t.noise_sigma)
