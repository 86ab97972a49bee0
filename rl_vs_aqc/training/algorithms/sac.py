"""SAC (Haarnoja et al. 2018) from TorchRL's parts: ``SACLoss`` (v2: the paper's critic twice, no
state-value net, the temperature α tuned to ``algo.target_entropy``), TD(0) targets on
``("next", "terminated")``, ``SoftUpdate`` of the target critics; the actor is the paper's trunk
(x → 25 tanh) with a Gaussian head (loc, scale) under a tanh onto ±u_max (``TanhNormal``).

Its noise-free policy is u_max·tanh(loc(x)), TanhNormal's deterministic sample (the median action):
the paper's :class:`Actor` whose output layer is the head's loc rows, so it is evaluated, kept and
cached as DDPG's is. ``train.update="fast"`` runs the same mathematics on plain tensors
(:class:`FastSACUpdate`).

SACLoss keeps no target actor; with ``algo.average_actor`` a Polyak average of the actor
(θ̄ ← (1 − τ) θ̄ + τ θ after every update, τ = ``train.tau``, as DDPG's target actor) is kept beside
it, outside the learning, and ``train.eval_target`` evaluates its deterministic policy as a candidate
(:func:`average_actor`)."""

from __future__ import annotations

import copy

import torch
from tensordict import TensorDictBase
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import Tensor, nn
from torchrl.envs import EnvBase
from torchrl.modules import ProbabilisticActor, TanhNormal
from torchrl.objectives import SACLoss, SoftUpdate, ValueEstimators

from rl_vs_aqc.config import RunConfig, SACConfig
from rl_vs_aqc.controllers.ddpg_nets import Actor
from rl_vs_aqc.training.algorithms.base import Agent, dims, make_critic, obs_key
from rl_vs_aqc.training.fast_update import FastSACUpdate


class GaussianActor(nn.Module):
    """The paper's actor trunk with 2m outputs: (loc, pre-scale), before TanhNormal."""

    def __init__(self, n: int, m: int, u_max: float, obs_scale: float, last_init: float | None):
        super().__init__()
        trunk = Actor(n, 2 * m, u_max=u_max, obs_scale=obs_scale, last_init=last_init)
        self.hidden, self.out = trunk.hidden, trunk.out
        self.m, self.u_max, self.obs_scale = m, u_max, obs_scale

    def forward(self, x: Tensor) -> Tensor:
        return self.out(torch.tanh(self.hidden(x * self.obs_scale)))

    def deterministic(self) -> Actor:
        """u_max·tanh(loc(x)) as an :class:`Actor` (a copy of the trunk and the loc rows)."""
        n = self.hidden.in_features
        actor = Actor(n, self.m, u_max=self.u_max, obs_scale=self.obs_scale, last_init=None)
        with torch.no_grad():
            actor.hidden.load_state_dict(self.hidden.state_dict())
            actor.out.weight.copy_(self.out.weight[: self.m])
            actor.out.bias.copy_(self.out.bias[: self.m])
        return actor


def build(cfg: RunConfig, env: EnvBase) -> Agent:
    t, a = cfg.train, cfg.algo
    assert isinstance(a, SACConfig)
    n, m = dims(cfg, env)
    net = GaussianActor(n, m, t.u_max, t.obs_scale, t.last_init)
    seq = nn.Sequential(net, NormalParamExtractor(scale_mapping=f"biased_softplus_{a.init_scale}"))
    head = TensorDictModule(seq, in_keys=[obs_key(cfg)], out_keys=["loc", "scale"])
    actor = ProbabilisticActor(head, in_keys=["loc", "scale"], spec=env.action_spec.clone(),
                               distribution_class=TanhNormal,
                               distribution_kwargs={"low": -t.u_max, "high": t.u_max}, return_log_prob=False)
    critic = make_critic(t, n, m, obs_key(cfg))
    loss = SACLoss(actor, critic, num_qvalue_nets=2, loss_function="l2", alpha_init=a.alpha_init,
                   target_entropy=-float(m) if a.target_entropy is None else a.target_entropy)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=t.gamma)
    target = SoftUpdate(loss, tau=t.tau)
    opt = torch.optim.Adam([
        {"params": list(loss.actor_network_params.values(True, True)), "lr": t.lr_actor},
        {"params": list(loss.qvalue_network_params.values(True, True)), "lr": t.lr_critic},
        {"params": [loss.log_alpha], "lr": a.lr_alpha}], foreach=True)

    if t.update == "fast":
        update = FastSACUpdate(loss, seq, opt, t.gamma, t.tau, t.u_max, key=obs_key(cfg)).update
    else:
        update = _stock_update(loss, opt, target)
    state = {"loss": loss, "opt": opt}
    if not a.average_actor:
        return Agent(policy=actor, loss=loss, update=update, actor=net.deterministic, state=state)
    average = average_actor(net)
    online, averaged = list(net.parameters()), list(average.parameters())

    def update_and_average(batch: TensorDictBase, i: int) -> dict[str, Tensor]:
        out = update(batch, i)
        with torch.no_grad():
            torch._foreach_lerp_(averaged, online, t.tau)
        return out
    return Agent(policy=actor, loss=loss, update=update_and_average, actor=net.deterministic,
                 state={**state, "actor_average": average}, target_actor=average.deterministic)


def average_actor(net: GaussianActor) -> GaussianActor:
    """The Polyak average's module: a frozen copy of ``net`` (its parameters start equal)."""
    average = copy.deepcopy(net)
    for p in average.parameters():
        p.requires_grad_(False)
    return average


def _stock_update(loss: SACLoss, opt: torch.optim.Optimizer, target: SoftUpdate):
    def update(batch: TensorDictBase, i: int) -> dict[str, Tensor]:
        out = loss(batch)
        opt.zero_grad(set_to_none=True)
        (out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]).backward()
        opt.step()
        target.step()
        return {"loss_value": out["loss_qvalue"].detach(), "loss_actor": out["loss_actor"].detach(),
                "loss_alpha": out["loss_alpha"].detach(), "alpha": out["alpha"].detach()}
    return update
