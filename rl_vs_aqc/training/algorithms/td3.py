"""TD3 (Fujimoto, van Hoof & Meger 2018) from TorchRL's parts: the paper's actor, the paper's critic
twice (``TD3Loss`` with ``num_qvalue_nets=2``: the target is the smaller of the two target critics
at the target actor's smoothed action, clipped to the action bound), TD(0) targets on
``("next", "terminated")``, the actor and the targets updated every ``algo.policy_delay`` critic
updates (``SoftUpdate``), Gaussian exploration (``AdditiveGaussianModule``, clipped to the bound).
``train.update="fast"`` runs the same mathematics on plain tensors (:class:`FastTD3Update`)."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.envs import EnvBase
from torchrl.modules import AdditiveGaussianModule
from torchrl.objectives import SoftUpdate, TD3Loss, ValueEstimators

from rl_vs_aqc.config import RunConfig, TD3Config
from rl_vs_aqc.training.algorithms.base import Agent, dims, make_actor, make_critic, obs_key, target_actor
from rl_vs_aqc.training.fast_update import FastTD3Update


def build(cfg: RunConfig, env: EnvBase) -> Agent:
    t, a = cfg.train, cfg.algo
    assert isinstance(a, TD3Config)
    n, m = dims(cfg, env)
    actor = TensorDictModule(make_actor(t, n, m), in_keys=[obs_key(cfg)], out_keys=["action"])
    critic = make_critic(t, n, m, obs_key(cfg))
    noise = AdditiveGaussianModule(spec=env.action_spec.clone(), sigma_init=1.0, sigma_end=1.0,
                                   annealing_num_steps=1, std=a.expl_sigma, safe=True)
    exploration = TensorDictSequential(actor, noise)
    loss = TD3Loss(actor, critic, bounds=(-t.u_max, t.u_max), num_qvalue_nets=2, policy_noise=a.policy_noise,
                   noise_clip=a.noise_clip, loss_function="l2", delay_actor=True, delay_qvalue=True)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=t.gamma)
    target = SoftUpdate(loss, tau=t.tau)
    actor_opt = torch.optim.Adam(list(loss.actor_network_params.values(True, True)), lr=t.lr_actor, foreach=True)
    critic_opt = torch.optim.Adam(list(loss.qvalue_network_params.values(True, True)), lr=t.lr_critic,
                                  foreach=True)

    if t.update == "fast":
        update = FastTD3Update(loss, actor_opt, critic_opt, t.gamma, t.tau, a.policy_delay, key=obs_key(cfg)).update
    else:
        update = _stock_update(loss, actor_opt, critic_opt, target, a.policy_delay)
    return Agent(policy=exploration, loss=loss, update=update, actor=lambda: actor.module,
                 target_actor=target_actor(loss, actor.module),
                 state={"loss": loss, "exploration": exploration, "actor_opt": actor_opt, "critic_opt": critic_opt},
                 noise_scale=lambda: float(noise.sigma) * a.expl_sigma)


def _stock_update(loss: TD3Loss, actor_opt, critic_opt, target: SoftUpdate, policy_delay: int):
    """TorchRL's loss: the critics every update, the actor and both targets every ``policy_delay``."""
    def update(batch: TensorDictBase, i: int) -> dict[str, torch.Tensor]:
        loss_value, _ = loss.value_loss(batch)
        critic_opt.zero_grad(set_to_none=True)
        loss_value.backward()
        critic_opt.step()
        out = {"loss_value": loss_value.detach()}
        if i % policy_delay == 0:
            loss_actor, _ = loss.actor_loss(batch)
            actor_opt.zero_grad(set_to_none=True)
            loss_actor.backward()
            actor_opt.step()
            target.step()
            out["loss_actor"] = loss_actor.detach()
        return out
    return update
