"""S DDPG seeds trained in one process, their updates fused: stacked networks, one vmapped
forward and one backward for all members, one Adam step over the stacked parameters.

Each member is an independent run: it is built exactly as :func:`rl_vs_aqc.training.loop.train_learner`
builds a single seed (``torch.manual_seed(seed)``, then its own TorchRL training env, actor and
critic, OU exploration, ``DDPGLoss``, replay buffer and ``Collector``), and every random draw it makes
(exploration noise, replay sampling, the collector's) runs on its own copy of the global RNG state,
swapped in around its calls. So a member sees the data the same seed sees alone; only the update is
shared, and it is per-member exact mathematics (the losses are summed over members, whose
parameters do not interact; Adam and the soft update are elementwise), so the members' weights agree
with single-seed training up to the rounding of batched matrix products
(``test_ensemble_members_follow_single_seed_training``).

Not provided for ensembles: checkpoints and resume, and restarts (``train.restart_at`` must be 0):
train a single seed for those.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable

import torch
from torch import Tensor
from torchrl.collectors import Collector

from rl_vs_aqc.config import RunConfig
from rl_vs_aqc.controllers.ddpg import StackedActorPolicy
from rl_vs_aqc.controllers.ddpg_nets import actor_forward, critic_forward
from rl_vs_aqc.design import AQCDesign
from rl_vs_aqc.envs.build import make_train_env
from rl_vs_aqc.training.algorithms.base import target_actor
from rl_vs_aqc.training.algorithms.ddpg import make_ddpg_agent, make_exploration, make_loss_module
from rl_vs_aqc.training.fast_update import _named
from rl_vs_aqc.training.loop import NominalEvaluator, Progress, TrainResult, make_replay_buffer

_SAMPLED = ("observation", "action", ("next", "observation"), ("next", "reward"), ("next", "terminated"))


class _Member:
    """One seed's training machinery, built in train_learner's order from ``torch.manual_seed(seed)``."""

    def __init__(self, cfg: RunConfig, design: AQCDesign):
        t = cfg.train
        torch.manual_seed(cfg.seed)
        self.env = make_train_env(cfg, design)
        n, m = self.env.observation_spec["observation"].shape[-1], self.env.action_spec.shape[-1]
        self.actor, self.critic = make_ddpg_agent(t, n, m)
        self.exploration = make_exploration(t, self.actor, self.env.action_spec)
        self.loss, _ = make_loss_module(t, self.actor, self.critic)
        self.buffer = make_replay_buffer(t)
        self.prog = Progress()
        per_batch = t.n_envs * t.episode_len
        self.collector = Collector(self.env, self.exploration, frames_per_batch=per_batch,
                                   total_frames=math.ceil(t.frames / per_batch) * per_batch,
                                   reset_at_each_iter=True, auto_register_policy_transforms=False)
        self.batches = iter(self.collector)
        self.batch_size = t.batch_size
        self.cfg = cfg
        self.target_actor = target_actor(self.loss, self.actor.module)
        self.rng = torch.get_rng_state()

    def step_noise(self, frames: int) -> None:
        if self.cfg.train.noise_decay_frames:
            self.exploration[-1].step(frames)

    def sample(self) -> dict[str, Tensor]:
        """A batch as ``buffer.sample()`` draws it (the storage's own index draw, on this member's
        RNG stream), read straight from the storage's tensors."""
        storage = self.buffer._storage
        idx = self.run(lambda: storage._rand_given_ndim(self.batch_size))
        data = storage._storage
        return {k: data.get(k)[idx] for k in _SAMPLED}

    def run(self, fn: Callable):
        """``fn()`` on this member's RNG stream."""
        torch.set_rng_state(self.rng)
        try:
            return fn()
        finally:
            self.rng = torch.get_rng_state()


class _Stacked:
    """The members' online and target parameters stacked along a leading member axis. Each member's
    own parameter tensors become views of its slice, so its collector and evaluator act with the
    current weights."""

    def __init__(self, params: list[dict[str, torch.Tensor]], grad: bool):
        self.stacked = {k: torch.stack([p[k].detach() for p in params]).requires_grad_(grad) for k in params[0]}
        for s, p in enumerate(params):
            for k, v in p.items():
                v.data = self.stacked[k].data[s]

    def tensors(self) -> list[torch.Tensor]:
        return list(self.stacked.values())


class EnsembleDDPGUpdate:
    """One DDPG update of every member (its own sampled batch): the mathematics of
    :class:`rl_vs_aqc.training.fast_update.FastDDPGUpdate`, vmapped over the member axis."""

    def __init__(self, members: list[_Member], t):
        losses = [mb.loss for mb in members]
        a, c = members[0].actor.module, members[0].critic.module
        self._mu = lambda p, x: actor_forward(p, x, a.u_max, a.obs_scale)
        self._q = lambda p, x, u: critic_forward(p, x, u, c.u_max, c.obs_scale)
        self.actor = _Stacked([_named(lo.actor_network_params) for lo in losses], True)
        self.critic = _Stacked([_named(lo.value_network_params) for lo in losses], True)
        self.t_actor = _Stacked([_named(lo.target_actor_network_params) for lo in losses], False)
        self.t_critic = _Stacked([_named(lo.target_value_network_params) for lo in losses], False)
        self.actor_opt = torch.optim.Adam(self.actor.tensors(), lr=t.lr_actor, foreach=True)
        self.critic_opt = torch.optim.Adam(self.critic.tensors(), lr=t.lr_critic, foreach=True)
        self.online = self.actor.tensors() + self.critic.tensors()
        self.target = [self.t_actor.stacked[k] for k in self.actor.stacked] + [
            self.t_critic.stacked[k] for k in self.critic.stacked]
        self.gamma, self.tau = t.gamma, t.tau

    def update(self, batches: list[dict[str, Tensor]]) -> tuple[Tensor, Tensor]:
        """``batches[s]`` is member s's sample; returns the per-member (loss_value, loss_actor)."""
        def stack(key):
            return torch.stack([b[key] for b in batches])
        s, a = stack("observation"), stack("action")
        with torch.no_grad():
            s2 = stack(("next", "observation"))
            q2 = self._q(self.t_critic.stacked, s2, self._mu(self.t_actor.stacked, s2)).squeeze(-1)
            notdone = (~stack(("next", "terminated"))).squeeze(-1).to(q2.dtype)
            y = stack(("next", "reward")).squeeze(-1) + self.gamma * notdone * q2
        loss_value = (self._q(self.critic.stacked, s, a).squeeze(-1) - y).pow(2).mean(-1)
        frozen = {k: v.detach() for k, v in self.critic.stacked.items()}
        loss_actor = -self._q(frozen, s, self._mu(self.actor.stacked, s)).squeeze(-1).mean(-1)
        self.actor_opt.zero_grad(set_to_none=True)
        self.critic_opt.zero_grad(set_to_none=True)
        (loss_value.sum() + loss_actor.sum()).backward()
        self.actor_opt.step()
        self.critic_opt.step()
        with torch.no_grad():
            torch._foreach_lerp_(self.target, self.online, self.tau)
        return loss_value.detach(), loss_actor.detach()


def train_ensemble(cfg: RunConfig, design: AQCDesign, seeds: tuple[int, ...],
                   on_batch: Callable[[int, _Member], None] | None = None,
                   stop_after_batches: int | None = None) -> list[TrainResult]:
    """Train DDPG for every seed in ``seeds`` at once (same ``cfg.train`` for all); returns each
    member's result as :func:`~rl_vs_aqc.training.loop.train_learner` does (the best actor kept)."""
    t = cfg.train
    torch.set_num_threads(t.threads)
    cfgs = [dataclasses.replace(cfg, seed=s) for s in seeds]
    members = [_Member(c, design) for c in cfgs]
    evaluator = NominalEvaluator(cfgs[0], design)  # one batched rollout evaluates every member
    upd = EnsembleDDPGUpdate(members, t)
    a = members[0].actor.module
    policy = StackedActorPolicy(upd.actor.stacked, a.u_max, a.obs_scale)
    targets = StackedActorPolicy(upd.t_actor.stacked, a.u_max, a.obs_scale) if t.eval_target else None
    start = time.perf_counter()
    K_g = design.K_g[0].flatten().tolist()
    n_batches = 0
    while members[0].prog.frames < t.frames:
        n_upd = 0
        for mb in members:  # every member runs the same schedule, so they earn the same updates
            batch = mb.run(lambda mb=mb: next(mb.batches))
            f0, n_upd = mb.prog.take_batch(mb.cfg, batch, mb.buffer, mb.step_noise)
        for _ in range(n_upd):
            upd.update([mb.sample() for mb in members])
        lead = members[0]
        evs = evs_t = None
        if lead.prog.frames // t.eval_every > f0 // t.eval_every or lead.prog.frames >= t.frames:
            evs = evaluator.many(policy, len(members))
            evs_t = evaluator.many(targets, len(members)) if targets is not None else None
        for s, mb in enumerate(members):
            mb.prog.updates += n_upd
            mb.prog.seconds = time.perf_counter() - start
            if evs is not None:
                mb.prog.curve.append({"frames": mb.prog.frames, "updates": mb.prog.updates,
                                      "seconds": mb.prog.seconds, **mb.prog.evaluate(evs[s], mb.actor.module)})
                if evs_t is not None:  # the target actor (Polyak average), kept when it scores better
                    mb.prog.evaluate(evs_t[s], mb.target_actor(), candidate="target")
                    mb.prog.curve[-1].update(eval_target_n_stable=evs_t[s]["n_stable"],
                                             eval_target_worst_tail=evs_t[s]["worst_tail"])
            if on_batch is not None:
                on_batch(s, mb)
        n_batches += 1
        if stop_after_batches is not None and n_batches >= stop_after_batches:
            break
    for mb in members:
        mb.collector.shutdown()
    return [mb.prog.result(t, mb.actor.module, K_g) for mb in members]
