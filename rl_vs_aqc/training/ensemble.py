"""S seeds of one learner (DDPG, TD3 or SAC) trained in one process, their updates fused: stacked
networks, one batched forward and one backward for all members, one Adam step over the stacked
parameters.

Each member is an independent run: it is built exactly as :func:`rl_vs_aqc.training.loop.train_learner`
builds a single seed (``torch.manual_seed(seed)``, then its own TorchRL training env with its training
distribution, the algorithm's agent, replay buffer and ``Collector``), and every random draw it makes
(exploration noise, replay sampling, the collector's, TD3's target smoothing and SAC's
reparametrized samples) runs on its own copy of the global RNG state, swapped in around its calls.
So a member sees the data the same seed sees alone; only the update is shared, and it is per-member
exact mathematics (the losses are summed over members, whose parameters do not interact; Adam and
the soft update are elementwise), so the members' weights agree with single-seed training up to the
rounding of batched matrix products (``test_ensemble_members_follow_single_seed_training``).
Adam keeps one step count per member (:class:`StackedAdam`), so a member can restart
(``train.restart_at``: fresh networks, optimizer state, buffer, exploration and seed, by the single-seed
rule) while the others go on; a restarted member follows the single seed's restarted training too.

Not provided for ensembles: checkpoints and resume: train a single seed for those.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from pathlib import Path

import torch
from tensordict.nn import NormalParamExtractor
from torch import Tensor
from torch.distributions.utils import _sum_rightmost
from torchrl.collectors import Collector
from torchrl.modules import TanhNormal
from torchrl.record.loggers import TensorboardLogger
from tqdm import tqdm

from rl_vs_aqc.config import RunConfig, TrainConfig
from rl_vs_aqc.controllers.ddpg import StackedActorPolicy
from rl_vs_aqc.controllers.ddpg_nets import _linear, actor_forward, critic_forward
from rl_vs_aqc.design import AQCDesign
from rl_vs_aqc.training.algorithms.base import obs_key
from rl_vs_aqc.training.fast_update import _named
from rl_vs_aqc.training.loop import (
    NominalEvaluator,
    Progress,
    TrainResult,
    _episode_stats,
    _log_row,
    _nominal_tail,
    attempt_machinery,
)


class _Member:
    """One seed's training machinery for one attempt, as train_learner builds it
    (:func:`~rl_vs_aqc.training.loop.attempt_machinery`), its collector for the frames left."""

    def __init__(self, cfg: RunConfig, design: AQCDesign, prog: Progress | None = None):
        t = cfg.train
        self.prog = prog or Progress()
        self.env, self.agent, self.buffer = attempt_machinery(cfg, design, self.prog.attempt)
        self.loss = self.agent.loss
        per_batch = t.n_envs * t.episode_len
        self.collector = Collector(self.env, self.agent.policy, frames_per_batch=per_batch,
                                   total_frames=math.ceil((t.frames - self.prog.frames) / per_batch) * per_batch,
                                   reset_at_each_iter=True, auto_register_policy_transforms=False)
        self.batches = iter(self.collector)
        self.batch_size = t.batch_size
        key = obs_key(cfg)
        self.keys = {"observation": key, "action": "action", "next_observation": ("next", key),
                     "reward": ("next", "reward"), "terminated": ("next", "terminated")}
        self.cfg = cfg
        self.rng = torch.get_rng_state()

    def sample(self) -> dict[str, Tensor]:
        """A batch as ``buffer.sample()`` draws it (the storage's own index draw, on this member's
        RNG stream), read straight from the storage's tensors."""
        storage = self.buffer._storage
        idx = self.run(lambda: storage._rand_given_ndim(self.batch_size))
        data = storage._storage
        return {name: data.get(k)[idx] for name, k in self.keys.items()}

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
            self.point(s, p)

    def point(self, s: int, params: dict[str, torch.Tensor]) -> None:
        """Member s's tensors become views of slice s (which takes their values first)."""
        with torch.no_grad():
            for k, v in params.items():
                self.stacked[k][s] = v.detach()
                v.data = self.stacked[k].data[s]

    def tensors(self) -> list[torch.Tensor]:
        return list(self.stacked.values())


class StackedAdam:
    """``torch.optim.Adam`` (betas 0.9, 0.999; eps 1e-8; no weight decay) over tensors stacked along
    a member axis, with one step count per member, so that one member can start afresh
    (:meth:`reset`) while the others go on. The update is Adam's, in torch's order:
    m ← lerp(m, g, 1 − β1), v ← β2 v + (1 − β2) g², p ← p − (lr / (1 − β1ᵗ)) · m / (√v / √(1 − β2ᵗ) + ε),
    with t the member's own step (``test_stacked_adam_is_adam_per_member``)."""

    def __init__(self, groups: list[tuple[list[Tensor], float]], members: int,
                 betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8):
        self.groups = groups
        self.betas, self.eps = betas, eps
        self.steps = torch.zeros(members, dtype=torch.float64)
        self.state = [[(torch.zeros_like(p), torch.zeros_like(p)) for p in ts] for ts, _ in groups]

    def zero_grad(self) -> None:
        for ts, _ in self.groups:
            for p in ts:
                p.grad = None

    @torch.no_grad()
    def step(self) -> None:
        b1, b2 = self.betas
        self.steps += 1
        bc1 = 1 - b1 ** self.steps
        bc2_sqrt = (1 - b2 ** self.steps).sqrt()
        for (ts, lr), state in zip(self.groups, self.state, strict=True):
            step_size = lr / bc1
            for p, (m, v) in zip(ts, state, strict=True):
                g, shape = p.grad, (-1,) + (1,) * (p.dim() - 1)
                m.lerp_(g, 1 - b1)
                v.mul_(b2).addcmul_(g, g, value=1 - b2)
                denom = (v.sqrt() / bc2_sqrt.to(p.dtype).view(shape)).add_(self.eps)
                p.sub_(step_size.to(p.dtype).view(shape) * (m / denom))

    def reset(self, s: int) -> None:
        """Member s starts afresh: step 0, both moments zero."""
        self.steps[s] = 0
        for state in self.state:
            for m, v in state:
                m[s] = 0
                v[s] = 0


def _stack(batches: list[dict[str, Tensor]], key: str) -> Tensor:
    return torch.stack([b[key] for b in batches])


def _target(batches: list[dict[str, Tensor]], gamma: float, q2: Tensor) -> Tensor:
    """TD(0) targets r + γ (1 − terminated) q2, per member and sample."""
    notdone = (~_stack(batches, "terminated")).squeeze(-1).to(q2.dtype)
    return _stack(batches, "reward").squeeze(-1) + gamma * notdone * q2


class EnsembleDDPGUpdate:
    """One DDPG update of every member (its own sampled batch): the mathematics of
    :class:`rl_vs_aqc.training.fast_update.FastDDPGUpdate`, batched over the member axis."""

    critic_name = "value"  # the loss's critic parameters: <critic>_network_params, target_<critic>_network_params

    def __init__(self, members: list[_Member], t: TrainConfig):
        self.u_max, self.obs_scale = t.u_max, t.obs_scale
        parts = [self._parts(mb) for mb in members]
        self.stacks = {name: _Stacked([p[name] for p in parts], not name.startswith("t_")) for name in parts[0]}
        self.actor, self.critic = self.stacks["actor"], self.stacks["critic"]
        self.t_actor, self.t_critic = self.stacks["t_actor"], self.stacks["t_critic"]
        S = len(members)
        self.actor_opt = StackedAdam([(self.actor.tensors(), t.lr_actor)], S)
        self.critic_opt = StackedAdam([(self.critic.tensors(), t.lr_critic)], S)
        self.opts = [self.actor_opt, self.critic_opt]
        self.online = self.actor.tensors() + self.critic.tensors()
        self.target = [self.t_actor.stacked[k] for k in self.actor.stacked] + [
            self.t_critic.stacked[k] for k in self.critic.stacked]
        self.gamma, self.tau = t.gamma, t.tau

    def _parts(self, member: _Member) -> dict[str, dict[str, Tensor]]:
        """A member's trained tensors by group (a group starting ``t_`` is a target, not trained)."""
        loss, c = member.loss, self.critic_name
        return {"actor": _named(loss.actor_network_params), "critic": _named(getattr(loss, f"{c}_network_params")),
                "t_actor": _named(loss.target_actor_network_params),
                "t_critic": _named(getattr(loss, f"target_{c}_network_params"))}

    def adopt(self, s: int, member: _Member) -> None:
        """Slot s takes ``member``'s (fresh) tensors and optimizer state: a restart."""
        for name, params in self._parts(member).items():
            self.stacks[name].point(s, params)
        for opt in self.opts:
            opt.reset(s)

    def _mu(self, p, x):
        return actor_forward(p, x, self.u_max, self.obs_scale)

    def _q(self, p, x, u):
        return critic_forward(p, x, u, self.u_max, self.obs_scale).squeeze(-1)

    def actor_params(self) -> dict[str, Tensor]:
        return self.actor.stacked

    def target_params(self) -> dict[str, Tensor] | None:
        return self.t_actor.stacked

    def update(self, batches: list[dict[str, Tensor]], i: int, members: list[_Member]) -> dict[str, Tensor]:
        """``batches[s]`` is member s's sample; returns the per-member losses."""
        s, a = _stack(batches, "observation"), _stack(batches, "action")
        with torch.no_grad():
            s2 = _stack(batches, "next_observation")
            y = _target(batches, self.gamma, self._q(self.t_critic.stacked, s2, self._mu(self.t_actor.stacked, s2)))
        loss_value = (self._q(self.critic.stacked, s, a) - y).pow(2).mean(-1)
        frozen = {k: v.detach() for k, v in self.critic.stacked.items()}
        loss_actor = -self._q(frozen, s, self._mu(self.actor.stacked, s)).mean(-1)
        self.actor_opt.zero_grad()
        self.critic_opt.zero_grad()
        (loss_value.sum() + loss_actor.sum()).backward()
        self.actor_opt.step()
        self.critic_opt.step()
        with torch.no_grad():
            torch._foreach_lerp_(self.target, self.online, self.tau)
        return {"loss_value": loss_value.detach(), "loss_actor": loss_actor.detach()}


def _twin_q(p: dict[str, Tensor], x: Tensor, u: Tensor, u_max: float, obs_scale: float) -> Tensor:
    """Both critics of every member: p (S, 2, ...), x (S, B, n), u (S, B, m) → (S, 2, B)."""
    S, C = x.shape[0], next(iter(p.values())).shape[1]
    flat = {k: v.reshape(S * C, *v.shape[2:]) for k, v in p.items()}
    def twice(z):
        return z.unsqueeze(1).expand(S, C, *z.shape[1:]).reshape(S * C, *z.shape[1:])
    return critic_forward(flat, twice(x), twice(u), u_max, obs_scale).reshape(S, C, -1)


class EnsembleTD3Update(EnsembleDDPGUpdate):
    """One TD3 update of every member: the mathematics of
    :class:`rl_vs_aqc.training.fast_update.FastTD3Update` (the critics every update; the actor and
    both targets every ``policy_delay``), batched over the member axis; each member's smoothing
    noise is drawn on its own RNG stream, first, as TD3Loss draws it."""

    critic_name = "qvalue"  # both critics stacked per member: (S, 2, ...)

    def __init__(self, members: list[_Member], t: TrainConfig):
        super().__init__(members, t)
        self.delay = members[0].cfg.algo.policy_delay
        self.noise, self.clip = members[0].loss.policy_noise, members[0].loss.noise_clip

    def update(self, batches: list[dict[str, Tensor]], i: int, members: list[_Member]) -> dict[str, Tensor]:
        s, a = _stack(batches, "observation"), _stack(batches, "action")
        noise = torch.stack([mb.run(lambda b=b: (torch.randn_like(b["action"]) * self.noise).clamp(
            -self.clip, self.clip)) for mb, b in zip(members, batches, strict=True)])
        with torch.no_grad():
            s2 = _stack(batches, "next_observation")
            a2 = (self._mu(self.t_actor.stacked, s2) + noise).clamp(-self.u_max, self.u_max)
            y = _target(batches, self.gamma, _twin_q(self.t_critic.stacked, s2, a2, self.u_max,
                                                     self.obs_scale).min(1)[0])
        q = _twin_q(self.critic.stacked, s, a, self.u_max, self.obs_scale)
        loss_value = (q - y.unsqueeze(1)).pow(2).sum(1).mean(-1)
        self.critic_opt.zero_grad()
        loss_value.sum().backward()
        self.critic_opt.step()
        out = {"loss_value": loss_value.detach()}
        if i % self.delay == 0:
            first = {k: v[:, :1].detach() for k, v in self.critic.stacked.items()}
            loss_actor = -_twin_q(first, s, self._mu(self.actor.stacked, s), self.u_max,
                                  self.obs_scale)[:, 0].mean(-1)
            self.actor_opt.zero_grad()
            loss_actor.sum().backward()
            self.actor_opt.step()
            with torch.no_grad():
                torch._foreach_lerp_(self.target, self.online, self.tau)
            out["loss_actor"] = loss_actor.detach()
        return out


class EnsembleSACUpdate(EnsembleDDPGUpdate):
    """One SAC update of every member: the mathematics of
    :class:`rl_vs_aqc.training.fast_update.FastSACUpdate` batched over the member axis (the actor's
    trunk, both critics and their targets stacked, one temperature per member); the two
    reparametrized samples are TorchRL's ``TanhNormal.rsample_and_log_prob`` over all members at
    once, each member's standard normal drawn on its own RNG stream, in SACLoss's order (next
    state, then state)."""

    def __init__(self, members: list[_Member], t: TrainConfig):
        losses = [mb.loss for mb in members]
        a = members[0].cfg.algo
        self.u_max, self.obs_scale = t.u_max, t.obs_scale
        actor = [_named(lo.actor_network_params) for lo in losses]
        self.names = {k.rsplit(".", 2)[-2] + "." + k.rsplit(".", 1)[-1]: k for k in actor[0]}  # hidden.weight → ...
        parts = [self._parts(mb) for mb in members]
        self.stacks = {name: _Stacked([p[name] for p in parts], not name.startswith("t_")) for name in parts[0]}
        self.actor, self.critic = self.stacks["actor"], self.stacks["critic"]
        self.t_critic, self.log_alpha = self.stacks["t_critic"], self.stacks["log_alpha"]
        self.t_actor = self.stacks.get("t_actor")  # the actors' Polyak averages (algo.average_actor)
        self.opt = StackedAdam([(self.actor.tensors(), t.lr_actor), (self.critic.tensors(), t.lr_critic),
                                (self.log_alpha.tensors(), a.lr_alpha)], len(members))
        self.opts = [self.opt]
        self.online = self.critic.tensors()
        self.target = [self.t_critic.stacked[k] for k in self.critic.stacked]
        self.extract = NormalParamExtractor(scale_mapping=f"biased_softplus_{a.init_scale}")
        self.entropy = float(losses[0].target_entropy)
        self.m = members[0].env.action_spec.shape[-1]
        self.gamma, self.tau = t.gamma, t.tau

    def _parts(self, member: _Member) -> dict[str, dict[str, Tensor]]:
        loss, average = member.loss, member.agent.state.get("actor_average")
        out = {"actor": _named(loss.actor_network_params), "critic": _named(loss.qvalue_network_params),
               "t_critic": _named(loss.target_qvalue_network_params), "log_alpha": {"log_alpha": loss.log_alpha}}
        if average is not None:  # named as the trunk is (hidden.weight, ..., out.bias)
            out["t_actor"] = dict(average.named_parameters())
        return out

    def _trunk(self) -> dict[str, Tensor]:
        return {k: self.actor.stacked[v] for k, v in self.names.items()}

    def actor_params(self) -> dict[str, Tensor]:
        """The noise-free actors u_max·tanh(loc(x)): the trunk and the head's loc rows (views)."""
        p = self._trunk()
        return {**p, "out.weight": p["out.weight"][:, : self.m], "out.bias": p["out.bias"][:, : self.m]}

    def target_params(self) -> dict[str, Tensor] | None:
        """The averaged actors' deterministic policies (the head's loc rows), or None without them."""
        if self.t_actor is None:
            return None
        p = self.t_actor.stacked
        return {**p, "out.weight": p["out.weight"][:, : self.m], "out.bias": p["out.bias"][:, : self.m]}

    def _sample(self, x: Tensor, members: list[_Member]) -> tuple[Tensor, Tensor]:
        p = self._trunk()
        h = torch.tanh(_linear(x * self.obs_scale, p["hidden.weight"], p["hidden.bias"]))
        loc, scale = self.extract(_linear(h, p["out.weight"], p["out.bias"]))
        # TanhNormal.rsample_and_log_prob for all members at once, each member's standard normal
        # drawn on its own stream as Normal.rsample draws it (torch.empty(shape).normal_())
        eps = torch.stack([mb.run(lambda: torch.empty(loc.shape[1:], dtype=loc.dtype).normal_()) for mb in members])
        dist = TanhNormal(loc, scale, low=-self.u_max, high=self.u_max)
        normal = dist.base_dist.base_dist
        preimage = normal.loc + eps * normal.scale
        transform = dist.transforms[0]
        sample = transform(preimage)
        log_prob = dist.base_dist.log_prob(preimage) - _sum_rightmost(
            transform.log_abs_det_jacobian(preimage, sample), len(dist.event_shape))
        return sample, log_prob

    def update(self, batches: list[dict[str, Tensor]], i: int, members: list[_Member]) -> dict[str, Tensor]:
        s, a = _stack(batches, "observation"), _stack(batches, "action")
        log_alpha = self.log_alpha.stacked["log_alpha"]
        alpha = log_alpha.detach().exp().unsqueeze(-1)  # (S, 1)
        with torch.no_grad():
            s2 = _stack(batches, "next_observation")
            a2, logp2 = self._sample(s2, members)
            q2 = _twin_q(self.t_critic.stacked, s2, a2, self.u_max, self.obs_scale)
            y = _target(batches, self.gamma, (q2 - alpha.unsqueeze(1) * logp2.unsqueeze(1)).min(1)[0])
        q = _twin_q(self.critic.stacked, s, a, self.u_max, self.obs_scale)
        loss_value = (q - y.unsqueeze(1)).pow(2).sum(1).mean(-1)
        a_new, logp = self._sample(s, members)
        frozen = {k: v.detach() for k, v in self.critic.stacked.items()}
        q_new = _twin_q(frozen, s, a_new, self.u_max, self.obs_scale).min(1)[0]
        loss_actor = (alpha * logp - q_new).mean(-1)
        loss_alpha = (-log_alpha.unsqueeze(-1) * (logp.detach() + self.entropy)).mean(-1)
        self.opt.zero_grad()
        (loss_actor.sum() + loss_value.sum() + loss_alpha.sum()).backward()
        self.opt.step()
        with torch.no_grad():
            torch._foreach_lerp_(self.target, self.online, self.tau)
            if self.t_actor is not None:
                trunk = self._trunk()
                torch._foreach_lerp_(list(self.t_actor.stacked.values()), [trunk[k] for k in self.t_actor.stacked],
                                     self.tau)
        return {"loss_value": loss_value.detach(), "loss_actor": loss_actor.detach(),
                "loss_alpha": loss_alpha.detach(), "alpha": alpha.squeeze(-1)}


UPDATES = {"ddpg": EnsembleDDPGUpdate, "td3": EnsembleTD3Update, "sac": EnsembleSACUpdate}


def train_ensemble(cfg: RunConfig, design: AQCDesign, seeds: tuple[int, ...],
                   on_batch: Callable[[int, _Member], None] | None = None,
                   stop_after_batches: int | None = None, log_dirs: list[Path | None] | None = None,
                   progress_bar: bool = False) -> list[TrainResult]:
    """Train the learner ``cfg.algo`` for every seed in ``seeds`` at once (same ``cfg.train`` for
    all); returns each member's result as :func:`~rl_vs_aqc.training.loop.train_learner` does (the
    best actor kept over its attempts, the curve with a row per batch). A member whose attempt the
    restart rule abandons (:meth:`Progress.judge_attempt`) restarts in its slot: fresh machinery
    for its next attempt, on the frames left. ``log_dirs[s]``: member s's TensorBoard curves
    (the single-seed tags)."""
    t = cfg.train
    torch.set_num_threads(t.threads)
    cfgs = [dataclasses.replace(cfg, seed=s) for s in seeds]
    members = [_Member(c, design) for c in cfgs]
    evaluator = NominalEvaluator(cfgs[0], design)  # one batched rollout evaluates every member
    upd = UPDATES[cfg.algo.name](members, t)
    key, n_state = obs_key(cfg), len(cfg.x0[0])
    policy = StackedActorPolicy(upd.actor_params(), t.u_max, t.obs_scale, key=key)
    tp = upd.target_params() if t.eval_target else None
    targets = StackedActorPolicy(tp, t.u_max, t.obs_scale, key=key) if tp is not None else None
    loggers = [TensorboardLogger(exp_name="train", log_dir=str(d)) if d else None for d in log_dirs or []]
    bar = tqdm(total=t.frames, unit="frame", desc=f"{cfg.algo.name.upper()} ×{len(seeds)}",
               disable=not progress_bar, mininterval=2.0)
    start = time.perf_counter()
    K_g = design.K_g[0].flatten().tolist()
    n_batches = 0
    while members[0].prog.frames < t.frames:
        earned, batches = set(), []
        for mb in members:
            batches.append(mb.run(lambda mb=mb: next(mb.batches)))
            f0, n_upd = mb.prog.take_batch(mb.cfg, batches[-1], mb.buffer, mb.agent.step_noise)
            earned.add(n_upd)
        if len(earned) > 1:  # a fresh attempt's buffer below one sample: not in lockstep any more
            raise RuntimeError(f"ensemble members earned different update counts {sorted(earned)}; "
                               "train.batch_size must not exceed one batch's frames")
        i0, losses = members[0].prog.updates, {}
        for j in range(n_upd):
            losses.update(upd.update([mb.sample() for mb in members], i0 + j, members))
        lead = members[0]
        evs = evs_t = None
        if lead.prog.frames // t.eval_every > f0 // t.eval_every or lead.prog.frames >= t.frames:
            evs = evaluator.many(policy, len(members))
            evs_t = evaluator.many(targets, len(members)) if targets is not None else None
        restarts = []
        for s, mb in enumerate(members):
            mb.prog.updates += n_upd
            mb.prog.seconds = time.perf_counter() - start
            ret, length, diverged = _episode_stats(batches[s])
            row = {"frames": mb.prog.frames, "updates": mb.prog.updates, "seconds": mb.prog.seconds,
                   "attempt": mb.prog.attempt, "episode_return": ret, "episode_length": length,
                   "diverged": diverged, "loss_value": math.nan, "loss_actor": math.nan,
                   **{k: float(v[s]) for k, v in losses.items()}, "noise_scale": mb.agent.noise_scale()}
            if evs is not None:
                row.update(mb.prog.evaluate(evs[s], mb.agent.actor(), n_state))
                tails = [_nominal_tail(evs[s])]
                if evs_t is not None:  # the target actor (Polyak average), kept when it scores better
                    mb.prog.evaluate(evs_t[s], mb.agent.target_actor(), n_state, candidate="target")
                    row.update(eval_target_n_stable=evs_t[s]["n_stable"],
                               eval_target_worst_tail=evs_t[s]["worst_tail"])
                    tails.append(_nominal_tail(evs_t[s]))
                if mb.prog.judge_attempt(t, min(tails)):
                    restarts.append(s)
            mb.prog.curve.append(row)
            if s < len(loggers) and loggers[s]:
                _log_row(loggers[s], row, K_g)
            if on_batch is not None:
                on_batch(s, mb)
        for s in restarts:  # a fresh attempt in slot s; the others go on
            members[s].collector.shutdown()
            members[s].prog.next_attempt()
            members[s] = _Member(cfgs[s], design, members[s].prog)
            upd.adopt(s, members[s])
        bar.update(batches[0].numel())
        n_full = sum(mb.prog.best.get("n_stable", 0) == evaluator.n_rollouts for mb in members)
        bar.set_postfix(all_stable=f"{n_full}/{len(members)}", attempts=sum(mb.prog.attempt for mb in members))
        n_batches += 1
        if stop_after_batches is not None and n_batches >= stop_after_batches:
            break
    bar.close()
    for lg in loggers:
        if lg:
            lg.experiment.flush()
    for mb in members:
        mb.collector.shutdown()
    return [dataclasses.replace(mb.prog.result(t, mb.agent.actor(), K_g, n_state), ensemble_size=len(members))
            for mb in members]
