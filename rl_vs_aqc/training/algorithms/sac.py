"""SAC (Haarnoja et al. 2018), TorchRL's ``SACLoss`` v2: the paper's critic twice, no state-value
net, the temperature α tuned to ``algo.target_entropy``; the actor is the paper's trunk
(x → 25 tanh) with a Gaussian head (loc, scale) under a tanh onto ±u_max (``TanhNormal``).
The critics' target is the smaller of r + γ (1 − terminated)(Q′(x′, a′) − α log π(a′|x′)),
a′ ~ π(·|x′); the actor loss α log π(a|x) − min Q(x, a), a ~ π(·|x), through the detached critics;
the temperature loss −log α (log π + H̄); one Adam step; the soft update of the target critics.

Its noise-free policy is u_max·tanh(loc(x)), TanhNormal's deterministic sample (the median action):
the paper's :class:`Actor` whose output layer is the head's loc rows, so it is evaluated, kept and
cached as DDPG's is. SACLoss keeps no target actor; with ``algo.average_actor`` a Polyak average of
the actor (θ̄ ← (1 − τ) θ̄ + τ θ after every update, τ = ``train.tau``) is kept beside it, outside
the learning, and ``train.eval_target`` evaluates its deterministic policy as a candidate.

:func:`build` makes one member's TorchRL modules; :class:`Update` is the update of S ≥ 1 members
at once, stacked."""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import ClassVar

import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import Tensor, nn
from torch.distributions.utils import _sum_rightmost
from torchrl.envs import EnvBase
from torchrl.modules import ProbabilisticActor, TanhNormal
from torchrl.objectives import SACLoss, SoftUpdate, ValueEstimators

from rl_vs_aqc.config import AlgoConfig, ConfigError, RunConfig
from rl_vs_aqc.controllers.networks import Actor, _linear
from rl_vs_aqc.training.algorithms.base import Agent, dims, last_init, make_critic, obs_key
from rl_vs_aqc.training.stacked import (
    Batch,
    StackedUpdate,
    Stream,
    named,
    td0_target,
    twin_head,
    twin_q,
    twin_state_path,
)


@dataclass(frozen=True)
class SACConfig(AlgoConfig):
    """SAC's settings (their values in conf/algo/sac.yaml)."""

    alpha_init: float              # initial temperature
    lr_alpha: float                # its learning rate
    target_entropy: float | None   # null: −m (TorchRL's "auto")
    init_scale: float              # the Gaussian's initial std before the tanh (×u_max in action units)
    average_actor: bool            # keep a Polyak average of the actor (τ = train.tau): the target-actor
                                   # candidate of train.eval_target (SACLoss keeps no target actor)
    seq_len: int                   # with algo.recurrent: the length L of the sequences an update samples
    burn_in: int                   # and their first steps, which only warm the memory up (no loss)

    RECURRENT: ClassVar[str | None] = "rl_vs_aqc.training.algorithms.sac_recurrent"

    def check(self) -> None:
        super().check()
        for key in ("alpha_init", "lr_alpha", "init_scale"):
            if getattr(self, key) <= 0:
                raise ConfigError(f"algo.{key}", getattr(self, key), "must be > 0")
        if self.recurrent and self.seq_len < 2:
            raise ConfigError("algo.seq_len", self.seq_len, "must be ≥ 2 with algo.recurrent")
        if self.recurrent and not 0 <= self.burn_in < self.seq_len:
            raise ConfigError("algo.burn_in", self.burn_in, f"must lie in [0, algo.seq_len = {self.seq_len})")


class GaussianActor(nn.Module):
    """The paper's actor trunk with 2m outputs: (loc, pre-scale), before TanhNormal."""

    def __init__(self, n: int, m: int, u_max: float, obs_scale: float, last_init: float | None, hidden: int):
        super().__init__()
        trunk = Actor(n, 2 * m, hidden=hidden, u_max=u_max, obs_scale=obs_scale, last_init=last_init)
        self.hidden, self.out = trunk.hidden, trunk.out
        self.m, self.u_max, self.obs_scale = m, u_max, obs_scale

    def forward(self, x: Tensor) -> Tensor:
        return self.out(torch.tanh(self.hidden(x * self.obs_scale)))

    def deterministic(self) -> Actor:
        """u_max·tanh(loc(x)) as an :class:`Actor` (a copy of the trunk and the loc rows)."""
        n = self.hidden.in_features
        actor = Actor(n, self.m, hidden=self.hidden.out_features, u_max=self.u_max, obs_scale=self.obs_scale,
                      last_init=None)
        with torch.no_grad():
            actor.hidden.load_state_dict(self.hidden.state_dict())
            actor.out.weight.copy_(self.out.weight[: self.m])
            actor.out.bias.copy_(self.out.bias[: self.m])
        return actor


def build(cfg: RunConfig, env: EnvBase) -> Agent:
    t, a = cfg.train, cfg.algo
    assert isinstance(a, SACConfig)
    n, m = dims(cfg, env)
    net = GaussianActor(n, m, cfg.action_bound, t.obs_scale, last_init(cfg), a.hidden).to(cfg.device)
    head = TensorDictModule(nn.Sequential(net, NormalParamExtractor(scale_mapping=f"biased_softplus_{a.init_scale}")),
                            in_keys=[obs_key(cfg)], out_keys=["loc", "scale"])
    actor = ProbabilisticActor(head, in_keys=["loc", "scale"], spec=env.action_spec.clone(),
                               distribution_class=TanhNormal,
                               distribution_kwargs={"low": -cfg.action_bound, "high": cfg.action_bound},
                               return_log_prob=False)
    loss = SACLoss(actor, make_critic(cfg, n, m), num_qvalue_nets=2, loss_function="l2",
                   alpha_init=a.alpha_init, target_entropy=-float(m) if a.target_entropy is None else a.target_entropy)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=t.gamma)
    SoftUpdate(loss, tau=t.tau)  # tells the loss its targets are updated: by Update.soft_update, stacked
    if not a.average_actor:
        return Agent(policy=actor, loss=loss, actor=net.deterministic)
    average = copy.deepcopy(net)  # the Polyak average, starting equal, never trained
    for p in average.parameters():
        p.requires_grad_(False)
    return Agent(policy=actor, loss=loss, actor=net.deterministic, average=average,
                 target_actor=average.deterministic)


class Update(StackedUpdate):
    """One SAC update of every member: ``SACLoss``'s three losses, one backward, one Adam step
    (actor, critics, temperature), ``SoftUpdate(τ)`` of the target critics (and the actors'
    Polyak averages), batched over the member axis. The two reparametrized samples are TorchRL's
    ``TanhNormal`` over all members at once, each member's standard normal drawn on its own stream,
    in SACLoss's order (next state, then state)."""

    def __init__(self, agents: list[Agent], cfg: RunConfig):
        t, a = cfg.train, cfg.algo
        self.names = {k.rsplit(".", 2)[-2] + "." + k.rsplit(".", 1)[-1]: k
                      for k in named(agents[0].loss.actor_network_params)}  # hidden.weight → its loss name
        super().__init__(agents, t.compile)
        self.opt = self.adam([(self.stacks["actor"].tensors(), t.lr_actor),
                              (self.stacks["critic"].tensors(), t.lr_critic),
                              (self.stacks["log_alpha"].tensors(), a.lr_alpha)])
        self.opts = [self.opt]
        self.follow(("critic", "t_critic"))
        self.extract = NormalParamExtractor(scale_mapping=f"biased_softplus_{a.init_scale}")
        self.entropy = float(agents[0].loss.target_entropy)
        self.m = self.stacks["actor"].stacked[self.names["out.weight"]].shape[1] // 2
        self.gamma, self.tau, self.u_max, self.obs_scale = t.gamma, t.tau, cfg.action_bound, t.obs_scale
        if "t_actor" in self.stacks:  # the averages follow the trunk (the same tensors in the same order)
            actor, average = self.stacks["actor"], self.stacks["t_actor"]
            assert [actor.spans[self.names[k]] for k in average.spans] == list(average.spans.values())
            self.online.append(actor.flat)
            self.target.append(average.flat)
        self._losses = self.compiled(self.losses)

    def parts(self, agent: Agent) -> dict[str, dict[str, Tensor]]:
        loss, average = agent.loss, agent.average
        out = {"actor": named(loss.actor_network_params), "critic": named(loss.qvalue_network_params),
               "t_critic": named(loss.target_qvalue_network_params), "log_alpha": {"log_alpha": loss.log_alpha}}
        if average is not None:
            out["t_actor"] = dict(average.named_parameters())
        return out

    def _trunk(self) -> dict[str, Tensor]:
        actor = self.stacks["actor"].stacked
        return {k: actor[v] for k, v in self.names.items()}

    def _loc_rows(self, p: dict[str, Tensor]) -> dict[str, Tensor]:
        return {**p, "out.weight": p["out.weight"][:, : self.m], "out.bias": p["out.bias"][:, : self.m]}

    def actor_params(self) -> dict[str, Tensor]:
        """The noise-free actors u_max·tanh(loc(x)): the trunk and the head's loc rows (views)."""
        return self._loc_rows(self._trunk())

    def target_params(self) -> dict[str, Tensor] | None:
        return self._loc_rows(self.stacks["t_actor"].stacked) if "t_actor" in self.stacks else None

    def _draws(self, batch: Batch, streams: list[Stream]) -> tuple[Tensor, Tensor]:
        """Each member's standard normals (S, B, m) of its two samples, on its own stream, in
        SACLoss's order (next state, then state), as ``Normal.rsample`` draws them
        (``torch.empty(shape).normal_()``), on the CPU whatever the device."""
        shape, flat = batch["action"].shape[1:], self.stacks["actor"].flat
        draws = [mb.run(lambda: [torch.empty(shape, dtype=flat.dtype).normal_() for _ in range(2)]) for mb in streams]
        return tuple(torch.stack([d[j] for d in draws]).to(flat.device) for j in range(2))

    def _sample(self, x: Tensor, eps: Tensor) -> tuple[Tensor, Tensor]:
        """``TanhNormal.rsample_and_log_prob`` of every member's actor at x with standard normals eps."""
        p = self._trunk()
        h = torch.tanh(_linear(x * self.obs_scale, p["hidden.weight"], p["hidden.bias"]))
        loc, scale = self.extract(_linear(h, p["out.weight"], p["out.bias"]))
        dist = TanhNormal(loc, scale, low=-self.u_max, high=self.u_max)
        normal = dist.base_dist.base_dist
        preimage = normal.loc + eps * normal.scale
        transform = dist.transforms[0]
        sample = transform(preimage)
        log_prob = dist.base_dist.log_prob(preimage) - _sum_rightmost(
            transform.log_abs_det_jacobian(preimage, sample), len(dist.event_shape))
        return sample, log_prob

    def losses(self, batch: Batch, eps2: Tensor, eps: Tensor) -> dict[str, Tensor]:
        """Every member's critic, actor and temperature losses (S,) and its α, differentiable."""
        s, a, st = batch["observation"], batch["action"], self.stacks
        log_alpha = st["log_alpha"].stacked["log_alpha"]
        alpha = log_alpha.detach().exp().unsqueeze(-1)  # (S, 1)
        with torch.no_grad():
            s2 = batch["next_observation"]
            a2, logp2 = self._sample(s2, eps2)
            q2 = twin_q(st["t_critic"].stacked, s2, a2, self.u_max, self.obs_scale)
            y = td0_target(batch, self.gamma, (q2 - alpha.unsqueeze(1) * logp2.unsqueeze(1)).min(1)[0])
        critic = st["critic"].stacked
        path = twin_state_path(critic, s, self.obs_scale)  # Q(s, a) and Q(s, ã): one state path
        q = twin_head(critic, path, a, self.u_max)
        loss_value = (q - y.unsqueeze(1)).pow(2).sum(1).mean(-1)
        a_new, logp = self._sample(s.detach(), eps)  # (a recurrent learner's memory is trained by the critic)
        frozen = {k: v.detach() for k, v in critic.items()}
        q_new = twin_head(frozen, path.detach(), a_new, self.u_max).min(1)[0]
        loss_actor = (alpha * logp - q_new).mean(-1)
        loss_alpha = (-log_alpha.unsqueeze(-1) * (logp.detach() + self.entropy)).mean(-1)
        return {"loss_value": loss_value, "loss_actor": loss_actor, "loss_alpha": loss_alpha,
                "alpha": alpha.squeeze(-1)}

    def update(self, batch: Batch, i: int, streams: list[Stream]) -> dict[str, Tensor]:
        out = self._losses(batch, *self._draws(batch, streams))
        self.opt.zero_grad()
        (out["loss_actor"].sum() + out["loss_value"].sum() + out["loss_alpha"].sum()).backward()
        self.opt.step()
        self.soft_update(self.tau)
        return {k: v.detach() for k, v in out.items()}
