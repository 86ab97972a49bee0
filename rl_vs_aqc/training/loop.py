"""One training loop for every learner (:mod:`rl_vs_aqc.training.algorithms`): a TorchRL
``Collector`` over the batched training env → ``TensorDictReplayBuffer`` → the algorithm's update →
every ``train.eval_every`` frames a frozen, noise-free evaluation with keep-best → a checkpoint.

S ≥ 1 seeds train at once (:func:`train`; a single seed is S = 1), each a :class:`Member` with its
own env, buffer and random stream, their plants stepped as one env (:mod:`rl_vs_aqc.envs.members`)
by one collector whose policy runs each member's exploration on its plants and its stream
(:class:`MembersPolicy`), their updates one stacked update. With
``train.restart_at`` > 0 a member's attempt at least ``restart_at`` frames old whose last three
evaluations all left some selection state outside ``train.restart_tail`` over the tail on the
nominal plant is abandoned while ``restart_at`` frames remain, and a new attempt (fresh networks,
buffer, exploration and seed) trains in its slot on the frames left, up to ``train.attempts`` in
all; the others go on. With ``train.eval_target`` the target actor (the Polyak average) is
evaluated and kept on the same terms as the actor.

Each collector batch is one episode of every training plant (``reset_at_each_iter``), so a
checkpoint at a batch boundary (``torchrl.checkpoint``: networks, optimizers, buffer, RNG states,
progress) holds the whole training state and ``train.resume=true`` continues exactly.
The evaluation runs the policy on the nominal plant (η ≡ 1, no switch) from held-out initial
states of the training box (:func:`selection_states`, never the run's test x0) and, when the
training distribution is randomized (``train.alpha2``, ``train.p_bar``), also
on fixed plants of that distribution; the best policy is kept (the final one may have drifted).
"""

from __future__ import annotations

import copy
import dataclasses
import importlib
import math
import time
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.checkpoint import Checkpoint, CheckpointError, GlobalRNGState
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers import RandomSampler
from torchrl.record.loggers import TensorboardLogger
from tqdm import tqdm

from rl_vs_aqc.config import RunConfig, TrainConfig
from rl_vs_aqc.controllers.actor_policy import policy_for, stacked_policy
from rl_vs_aqc.controllers.networks import Actor, policy_at_origin
from rl_vs_aqc.controllers.recurrent import MEMORY, frame_scale, memory_before
from rl_vs_aqc.design import AQCDesign
from rl_vs_aqc.envs.build import make_env, make_plants, make_train_env
from rl_vs_aqc.envs.members import MembersEnv, members_env
from rl_vs_aqc.envs.transforms import SWITCH_STEPS, EpisodeConditions
from rl_vs_aqc.evaluation.grid import make_grid
from rl_vs_aqc.evaluation.rollout import METRIC_KEYS, rollout
from rl_vs_aqc.file_formats import UntrustedFileError, check_archive
from rl_vs_aqc.training import sequences
from rl_vs_aqc.training.algorithms.base import Agent, make_actor, obs_key
from rl_vs_aqc.training.prior import residual_prior
from rl_vs_aqc.verdicts import rollout_metrics, tail_length

CHECKPOINT_NAME = "checkpoint.zip"
ATTEMPT_STRIDE = 1_000_003  # attempt j of seed s trains from seed s + ATTEMPT_STRIDE · j
RESTART_EVALS = 3           # an attempt restarts when this many evaluations in a row were hopeless


class CheckpointDamaged(RuntimeError):
    """A training checkpoint that fails its integrity checks, or holds a member that is not data
    (:func:`~rl_vs_aqc.file_formats.check_archive`); it is never loaded."""


def buffer_keys(cfg: RunConfig) -> tuple:
    """What a member's buffer stores of each transition (a recurrent learner: with the memory's state
    before it and whether an episode starts there)."""
    key = obs_key(cfg)
    stored = sequences.STORED if cfg.algo.recurrent else ()
    return (key, "action", ("next", key), ("next", "reward"), ("next", "done"), ("next", "terminated"), *stored)


def batches(t: TrainConfig) -> int:
    """The collector batches of a training: ``train.frames`` in whole batches of n_envs episodes."""
    return math.ceil(t.frames / t.n_envs / t.episode_len)


def make_replay_buffer(t: TrainConfig, device: str) -> TensorDictReplayBuffer:
    """``train.buffer_size`` transitions, or as many as a training writes when that is fewer (its
    frames, twice with ``train.mirror``): the same buffer, since it never fills, without allocating
    (and checkpointing) the capacity it never uses: 1M × the observation's width by default."""
    capacity = min(t.buffer_size, batches(t) * t.n_envs * t.episode_len * (2 if t.mirror else 1))
    return TensorDictReplayBuffer(storage=LazyTensorStorage(capacity, device=device), sampler=RandomSampler(),
                                  batch_size=t.batch_size)


# ------------------------------------------------------------------ evaluation
def selection_states(t: TrainConfig, n: int) -> list[list[float]]:
    """The training's own held-out initial states, on which keep-best and the restart rule judge a
    policy: ``t.selection_states`` points of a Latin hypercube of the training box
    [x0_low, x0_high]ⁿ drawn with ``t.selection_seed`` (one per stratum of each axis, so the box's
    edges are covered). They depend on the train group alone, never on the run's test ``x0``, so
    the test x0 are states the selection never saw and a run with other x0 reuses the policy."""
    from scipy.stats import qmc

    u = qmc.LatinHypercube(d=n, seed=np.random.default_rng(t.selection_seed)).random(t.selection_states)
    return (t.x0_low + (t.x0_high - t.x0_low) * u).tolist()


class SelectionEvaluator:
    """Noise-free rollouts of an actor from the selection states (:func:`selection_states`, or the
    given ``x0``): on the nominal plant (η ≡ 1, no switch) and, for a randomized training
    distribution, on its corner plants: α2 ∈ {lo, mid, hi} of ``train.alpha2`` switched at
    t_d ∈ {10, 30}, and p̄ = the top of ``train.p_bar`` over two channel seeds. A policy is kept for
    the stable rollouts it has on all of them."""

    def __init__(self, cfg: RunConfig, design: AQCDesign, x0: list[list[float]] | None = None):
        p, t = cfg.plant, cfg.train
        H = cfg.eval.horizon
        nominal = dataclasses.replace(cfg, plant=p.without_switch())
        x0 = [list(map(float, v)) for v in x0] if x0 is not None else selection_states(t, len(cfg.x0[0]))
        self.parts = [(nominal, make_grid([math.nan if p.explicit else p.alpha1], [0.0], [H + 1], x0, 1))]
        if t.alpha2 is not None or t.p_bar is not None:
            lo, hi = t.alpha2 or (p.alpha1, p.alpha1)
            alpha2 = sorted({lo, (lo + hi) / 2, hi}) if t.alpha2 else [p.alpha1]
            t_d = list(SWITCH_STEPS) if t.alpha2 else [H + 1]
            p_bar = [t.p_bar[1]] if t.p_bar else [0.0]
            base = nominal if t.alpha2 is None else cfg
            self.parts.append((base, make_grid(alpha2, p_bar, t_d, x0, 2 if p_bar[0] > 0 else 1)))
        self.plants = [make_plants(c, g) for c, g in self.parts]
        self.n_rollouts = sum(len(g) for _, g in self.parts)  # n_stable of a policy stable on all
        self.cfg, self.design, self.n_state = nominal, design, len(x0[0])

    def __call__(self, actor: Actor) -> dict[str, float]:
        return self.many(policy_for(copy.deepcopy(actor).float(), gain=False, key=obs_key(self.cfg),
                                    n_state=self.n_state), 1)[0]

    def many(self, policy: TensorDictModuleBase, members: int) -> list[dict[str, float]]:
        """``policy`` acting on ``members`` copies of the evaluation plants at once (member-major:
        member s holds plants s·n … (s+1)·n − 1 of each part); one evaluation per member."""
        ev = self.cfg.eval
        per_part = []
        for (cfg, grid), plants in zip(self.parts, self.plants, strict=True):
            n0 = len(grid)
            g = grid if members == 1 else grid.subset(torch.arange(n0).repeat(members))
            env = make_env(cfg, g, plants if members == 1 else make_plants(cfg, g), self.design, cfg.algo.name,
                           prior=residual_prior(cfg, self.design))
            traj = rollout(env, policy, ev.horizon, keep=METRIC_KEYS)
            m = rollout_metrics(traj["x"], traj["v"], traj["eta"], traj["sector_violation"], traj["m2"],
                                traj["ctrl_on"], traj["diverged"], tol=ev.tol, x_div=ev.x_div,
                                tail_fraction=ev.tail_fraction)
            norms = traj["x"].norm(dim=-1).nan_to_num(math.inf)
            tails = norms[:, -tail_length(ev.horizon, ev.tail_fraction):].amax(1)
            per_part.append([(m["stable"][s * n0:(s + 1) * n0], tails[s * n0:(s + 1) * n0],
                              m["iae"][s * n0:(s + 1) * n0]) for s in range(members)])
        out = []
        for s in range(members):
            parts = [pp[s] for pp in per_part]
            stable = torch.cat([st for st, _, _ in parts])
            res = {"n_stable": int(stable.sum()), "stable_fraction": float(stable.double().mean()),
                   "worst_tail": float(max(float(tl.max()) for _, tl, _ in parts)),
                   "iae": float(sum(float(i.sum()) for _, _, i in parts))}
            if len(parts) > 1:  # the nominal plant's own share (what the restart rule judges)
                res["nominal_n_stable"] = int(parts[0][0].sum())
                res["nominal_worst_tail"] = float(parts[0][1].max())
            out.append(res)
        return out


def _nominal_tail(ev: dict[str, float]) -> float:
    """The worst-x0 tail on the nominal plant: a randomized distribution's corner plants (α2 = hi
    with loss, say) may be beyond any policy, so whether an attempt has learned is judged here."""
    return ev.get("nominal_worst_tail", ev["worst_tail"])


def eval_score(ev: dict[str, float]) -> tuple[float, float, float]:
    """Best first: more stable x0, then a smaller worst tail, then a smaller IAE."""
    return (ev["n_stable"], -ev["worst_tail"], -ev["iae"])


# ------------------------------------------------------------------ training
@dataclass
class Progress:
    """The loop's own state, checkpointed with the rest."""

    frames: int = 0
    batches: int = 0
    updates: int = 0
    seconds: float = 0.0
    best: dict = field(default_factory=dict)
    best_actor: dict = field(default_factory=dict)
    curve: list = field(default_factory=list)
    env_rng: dict | None = None  # the training env's random state (_env_state)
    attempt: int = 0             # the attempt training now (train.restart_at)
    attempt_start: int = 0       # the frames at which it began
    recent_tails: list = field(default_factory=list)  # its last evaluations' worst-x0 tails
    rng: torch.Tensor | None = None  # the member's random stream (Member.rng) at the checkpoint
    cuda_rng: torch.Tensor | None = None  # and its CUDA generator's (Member.cuda_rng), on a GPU

    def state_dict(self) -> dict:
        return dict(self.__dict__)

    def load_state_dict(self, state: dict) -> None:
        self.__dict__.update(state)

    def take_batch(self, cfg: RunConfig, batch: TensorDictBase, buffer: TensorDictReplayBuffer,
                   agent: Agent) -> tuple[int, int]:
        """Count a collected batch, step the agent's noise schedule and store its transitions
        (mirrored too with ``train.mirror``); returns the frames before it and the updates it earns."""
        t = cfg.train
        f0 = self.frames
        self.frames += batch.numel()
        self.batches += 1
        agent.step_noise(batch.numel())
        data = batch.reshape(-1).select(*buffer_keys(cfg))
        buffer.extend(torch.cat([data, reflected(cfg, data, agent)]) if t.mirror else data)
        if self.frames > t.learning_starts and len(buffer) >= t.batch_size:
            return f0, int(round(batch.numel() * (cfg.algo.updates_per_frame or t.updates_per_frame)))
        return f0, 0

    def keep_best(self, ev: dict[str, float], actor: Actor, n_state: int | None = None,
                 candidate: str = "online") -> dict:
        """Keep ``actor`` if its evaluation ``ev`` is the best so far; returns the curve's fields
        (the evaluation, μ(0) and ∂μ/∂x(0))."""
        mu0, J0 = policy_at_origin(actor, n_state)
        if not self.best or eval_score(ev) > eval_score(self.best):
            self.best = {**ev, "frames": self.frames, "attempt": self.attempt, "candidate": candidate}
            self.best_actor = copy.deepcopy(actor.state_dict())
        return {**{f"eval_{k}": v for k, v in ev.items()}, "mu0": mu0.flatten().tolist(),
                "J0": J0.flatten().tolist()}

    def judge_attempt(self, t: TrainConfig, tail: float) -> bool:
        """Note an evaluation's nominal worst-x0 tail (the best candidate's); True when the attempt
        should restart: at least ``restart_at`` frames old, its last ``RESTART_EVALS`` tails all above
        ``restart_tail``, another attempt allowed and ``restart_at`` frames left for it."""
        self.recent_tails = [*self.recent_tails[-(RESTART_EVALS - 1):], tail]
        return (t.restart_at > 0 and self.attempt + 1 < t.attempts
                and self.frames - self.attempt_start >= t.restart_at
                and t.frames - self.frames >= t.restart_at  # room for the next attempt
                and len(self.recent_tails) == RESTART_EVALS
                and min(self.recent_tails) > t.restart_tail)

    def next_attempt(self) -> None:
        self.attempt, self.attempt_start, self.recent_tails = self.attempt + 1, self.frames, []

    def result(self, actor: Actor, K_g: list[float], n_state: int | None = None) -> TrainResult:
        """The kept actor (the current one if none was evaluated) as the training's result."""
        best = copy.deepcopy(actor)
        best.load_state_dict(self.best_actor or actor.state_dict())
        mu0, J0 = policy_at_origin(best, n_state)
        return TrainResult(actor=best, best=self.best, curve=self.curve, frames=self.frames, updates=self.updates,
                           seconds=self.seconds,
                           origin={"mu0": mu0.flatten().tolist(), "J0": J0.flatten().tolist(), "K_g": K_g})


@dataclass
class TrainResult:
    actor: Actor
    best: dict
    curve: list
    frames: int
    updates: int
    seconds: float
    origin: dict
    resumed_from: int | None = None  # the frames at the checkpoint a resumed training loaded (None: fresh)
    ensemble_size: int = 1           # the members trained together (``seconds`` is the ensemble's wall)


def mirrored(data: TensorDictBase, key: str = "observation", n_state: int | None = None) -> TensorDictBase:
    """The transitions reflected through the origin, (−x, −u, r, −x′, d): exact samples of the same
    MDP, since the plant is linear, q is odd (q(−u) = −q(u)), the level rules depend on x and u only
    through quadratic forms, and the reward depends on ‖x′‖ only. An observation [x, η, ηv] is
    reflected to [−x, η, −ηv] (the channel does not depend on the sign; ``n_state`` = len(x)), and
    each of the k frames of ``algo.history`` alike."""
    out = data.clone()
    obs = data.get(key)
    sign = -torch.ones(obs.shape[-1], dtype=obs.dtype, device=obs.device)
    if key != "observation":
        sign[n_state::n_state + 1 + data.get("action").shape[-1]] = 1.0  # each frame's ack
    for k in (key, ("next", key)):
        out.set(k, data.get(k) * sign)
    out.set("action", -data.get("action"))
    return out


def reflected(cfg: RunConfig, data: TensorDictBase, agent: Agent) -> TensorDictBase:
    """A collector batch's transitions (its rows end to end, one episode's start each) mirrored
    (:func:`mirrored`); a recurrent learner's with the memory's state over the mirrored frames, as if
    that trajectory had been collected (:func:`~rl_vs_aqc.controllers.recurrent.memory_before`, the
    agent's memory being the one that collected the batch)."""
    key, n_state = obs_key(cfg), len(cfg.x0[0])
    out = mirrored(data, key, n_state)
    if agent.encoder is None:
        return out
    f = out.get(key).view(-1, cfg.train.episode_len, out.get(key).shape[-1])
    scale = frame_scale(f.shape[-1], out.get("action").shape[-1], cfg.train.obs_scale, cfg.action_bound)
    states = memory_before(agent.encoder, f, out.get("is_init").view(f.shape[:2]), scale)
    for k, v in zip(MEMORY, states, strict=True):
        out.set(k, v.reshape(out.get(k).shape).to(out.get(k).dtype))
    return out


def _episode_stats(batch: TensorDictBase) -> tuple[float, float, int]:
    """Mean return and length of the trajectories in a batch, and how many diverged (T_h)."""
    ids = batch["collector", "traj_ids"].reshape(-1).cpu()
    ids = ids - ids.min()
    r = batch["next", "reward"].reshape(-1).double().cpu()
    ret = torch.zeros(int(ids.max()) + 1, dtype=torch.float64).index_add_(0, ids, r)
    length = torch.bincount(ids).double()
    keep = length > 0
    return float(ret[keep].mean()), float(length[keep].mean()), int(batch["next", "terminated"].sum())


def _load_checkpoint(ckpt: Checkpoint, work_dir: Path) -> bool:
    """Load the last checkpoint in ``work_dir`` into ``ckpt``'s objects; False when there is none.
    A run killed inside torchrl's publish (old file moved aside, new one not yet renamed in) left
    the last complete checkpoint under the moved-aside name."""
    source = Path(work_dir) / CHECKPOINT_NAME
    if not source.exists():
        backups = sorted(Path(work_dir).glob(f".{CHECKPOINT_NAME}.backup-*"), key=lambda p: p.stat().st_mtime)
        if not backups:
            return False
        source = backups[-1]
    try:
        check_archive(source)  # TorchRL and tensordict unpickle what they find in it
        ckpt.load(source)
    except UntrustedFileError as e:
        raise CheckpointDamaged(f"checkpoint {source} was not loaded ({e}); "
                                "delete it to train from the start") from None
    except (CheckpointError, zipfile.BadZipFile, OSError, RuntimeError, ValueError, KeyError) as e:
        raise CheckpointDamaged(f"checkpoint {source} is damaged and was not loaded ({e}); "
                                "delete it to train from the start") from None
    return True


def _env_state(env) -> dict:
    """The training env's own random state: its generator (x0 draws and episode conditions) and
    the episodes begun (the channel stream of the next one)."""
    cond = [tr for tr in env.transform if isinstance(tr, EpisodeConditions)]
    return {"gen": env.base_env._gen.get_state(), "episodes": cond[0].episodes if cond else 0}


def _set_env_state(env, state: dict) -> None:
    env.base_env._gen.set_state(state["gen"])
    for tr in env.transform:
        if isinstance(tr, EpisodeConditions):
            tr.episodes = state["episodes"]


class Member:
    """One seed's training for one attempt: its env (whose plants the members' env steps), agent
    and buffer, built from ``torch.manual_seed(seed + ATTEMPT_STRIDE · attempt)`` (attempt 0 is the
    seed itself), and its own copy of the global RNG state, swapped in around every draw it makes
    (exploration, replay sampling, the update's noise): so a member sees the data its seed sees
    alone, whatever else trains beside it. On a GPU (``cfg.device``) the member's copy of the CUDA
    generator's state is swapped in too (TorchRL's exploration modules draw there)."""

    def __init__(self, cfg: RunConfig, design: AQCDesign, prog: Progress):
        t, self.cfg, self.prog = cfg.train, cfg, prog
        acfg = dataclasses.replace(cfg, seed=cfg.seed + ATTEMPT_STRIDE * prog.attempt)
        torch.manual_seed(acfg.seed)
        self.env = make_train_env(acfg, design, prior=residual_prior(acfg, design))
        self.agent = learner(cfg).build(acfg, self.env)
        self.buffer = make_replay_buffer(t, cfg.device)
        key = obs_key(cfg)
        self.keys = {"observation": key, "action": "action", "next_observation": ("next", key),
                     "reward": ("next", "reward"), "terminated": ("next", "terminated")}
        if cfg.algo.recurrent:
            self.keys.update(is_init="is_init", **dict(zip(sequences.AT_START, MEMORY, strict=True)))
        self.device = torch.device(cfg.device)
        self.gen = torch.Generator()  # the member's CPU stream, between the draws it makes
        self.gen.set_state(torch.get_rng_state())
        self.cuda_rng = torch.cuda.get_rng_state(self.device) if self.device.type == "cuda" else None

    @property
    def rng(self) -> torch.Tensor:
        """The state of the member's CPU stream (what a checkpoint holds)."""
        return self.gen.get_state()

    @rng.setter
    def rng(self, state: torch.Tensor) -> None:
        self.gen.set_state(state)

    def run(self, fn: Callable):
        """``fn()`` on this member's RNG stream (torch's global generators set to it)."""
        torch.set_rng_state(self.gen.get_state())
        if self.cuda_rng is not None:
            torch.cuda.set_rng_state(self.cuda_rng, self.device)
        try:
            return fn()
        finally:
            self.gen.set_state(torch.get_rng_state())
            if self.cuda_rng is not None:
                self.cuda_rng = torch.cuda.get_rng_state(self.device)

    def start(self) -> None:
        """What a fresh TorchRL collector does on its env and policy before its first batch (one
        reset, one policy step on it), so a fresh attempt's draws are those of its env collected
        alone (``test_members_collect_what_each_collects_alone``)."""
        self.run(lambda: self.agent.policy(self.env.reset()))

    def columns(self) -> dict[str, torch.Tensor]:
        """The buffer's storage tensor of each batch key, by the update's names (all its rows; the
        first ``len(storage)`` hold transitions)."""
        stored = self.buffer._storage._storage
        return {name: stored.get(k) for name, k in self.keys.items()}

    def new_batch(self, S: int, columns: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """An empty stacked batch for S members: (S, B, ...) per key; a recurrent learner's, its
        sequences (S, n, L, ...), their stored states (S, n, 1, H) and loss steps' starts (S, n)."""
        t, a = self.cfg.train, self.cfg.algo
        if not a.recurrent:
            return {k: c.new_empty((S, t.batch_size, *c.shape[1:])) for k, c in columns.items()}
        n = sequences.count(t.batch_size, a.seq_len, a.burn_in)
        out = {k: c.new_empty((S, n, *(() if k in sequences.AT_START else (a.seq_len,)), *c.shape[1:]))
               for k, c in columns.items()}
        out["first"] = torch.empty((S, n), dtype=torch.long, device=self.device)
        return out

    def sample_into(self, batch: dict[str, torch.Tensor], s: int, columns: dict[str, torch.Tensor]) -> None:
        """Row s of the stacked ``batch`` (S, B, ...) takes a sample as ``buffer.sample()`` draws it on
        the CPU (``torch.randint`` over the stored frames, on this member's stream, whatever the
        storage's device), read from the storage's ``columns``; a recurrent learner's, its sequences
        (:func:`~rl_vs_aqc.training.sequences.sample_starts`, on the same stream)."""
        if self.cfg.algo.recurrent:
            return self._sample_sequences(batch, s, columns)
        storage = self.buffer._storage
        B = next(iter(batch.values())).shape[1]
        idx = torch.randint(0, len(storage), (B,), generator=storage._rng or self.gen).to(self.device)
        for name, col in columns.items():
            torch.index_select(col, 0, idx, out=batch[name][s])

    def _sample_sequences(self, batch: dict[str, torch.Tensor], s: int, columns: dict[str, torch.Tensor]) -> None:
        a, T = self.cfg.algo, self.cfg.train.episode_len
        storage = self.buffer._storage
        n = batch["first"].shape[1]
        starts, first = sequences.sample_starts(len(storage) // T, T, a.seq_len, a.burn_in, n,
                                                    storage._rng or self.gen)
        starts = starts.to(self.device)
        idx = (starts.unsqueeze(-1) + torch.arange(a.seq_len, device=self.device)).reshape(-1)
        for name, col in columns.items():
            rows = starts if name in sequences.AT_START else idx
            torch.index_select(col, 0, rows, out=batch[name][s].view(-1, *col.shape[1:]))
        batch["first"][s] = first.to(self.device)

    def objects(self, s: int) -> dict:
        """What a checkpoint holds of member s besides the stacked update."""
        return {f"buffer{s}": self.buffer, f"progress{s}": self.prog,
                **{f"{k}{s}": v for k, v in self.agent.state.items()}}


class MembersPolicy(TensorDictModuleBase):
    """Each member's exploration policy on its own plants of the members' env, on its own stream."""

    def __init__(self, members: list[Member]):
        super().__init__()
        self.members = members  # the loop's list: a restarted slot's new member acts from then on
        self.n = members[0].cfg.train.n_envs
        self.in_keys, self.out_keys = members[0].agent.policy.in_keys, members[0].agent.policy.out_keys

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        parts = tensordict.split(self.n)
        return torch.cat([mb.run(lambda mb=mb, td=td: mb.agent.policy(td))
                          for mb, td in zip(self.members, parts, strict=True)])


def _collector(cfg: RunConfig, design: AQCDesign, members: list[Member]) -> tuple[MembersEnv, Collector]:
    """One collector over every member's plants: a batch is one episode of each (``reset_at_each_iter``)."""
    t = cfg.train
    env = members_env(cfg, design, [mb.env for mb in members], prior=residual_prior(cfg, design))
    per_batch = env.batch_size[0] * t.episode_len
    collector = Collector(env, MembersPolicy(members), frames_per_batch=per_batch,
                          total_frames=batches(t) * per_batch,
                          reset_at_each_iter=True, auto_register_policy_transforms=False, trust_policy=True,
                          device=cfg.device)  # env, policy and batch on one device: no copy a step
    return env, collector


def learner(cfg: RunConfig) -> ModuleType:
    """The module of the learner ``cfg.algo``: the one that defines its settings class (``build``,
    ``Update``), whichever package it sits in; with ``algo.recurrent`` the module its settings name
    for its recurrent form."""
    return importlib.import_module(cfg.algo.RECURRENT if cfg.algo.recurrent else type(cfg.algo).__module__)


def _checkpoint(members: list[Member], upd) -> Checkpoint:
    # one ZIP archive, written to a temporary name and renamed: a reader sees a whole checkpoint or
    # none, and the archive's CRC-32s catch a damaged one
    objs = {"update": upd, "rng": GlobalRNGState()}
    for s, mb in enumerate(members):
        objs.update(mb.objects(s))
    return Checkpoint(format="archive", **objs)


def _resume(cfgs: list[RunConfig], design: AQCDesign, members: list[Member], upd, env: MembersEnv,
            work_dir: Path) -> bool:
    """Load the last checkpoint in ``work_dir`` into the members and the update; a member whose
    checkpoint is a later attempt's is rebuilt for that attempt first. False when there is none."""
    if not _load_checkpoint(_checkpoint(members, upd), work_dir):
        return False
    later = [s for s, mb in enumerate(members) if mb.prog.attempt > 0]
    for s in later:
        members[s] = Member(cfgs[s], design, members[s].prog)
        upd.adopt(s, members[s].agent)
        env.adopt(s, members[s].env)
    if later:
        _load_checkpoint(_checkpoint(members, upd), work_dir)
    for mb in members:  # the collector's start-up drew: continue from the checkpoint's states
        mb.rng, mb.cuda_rng = mb.prog.rng, mb.prog.cuda_rng
        _set_env_state(mb.env, mb.prog.env_rng)
    done = members[0].prog.frames
    print(f"{cfgs[0].algo.name.upper()} seeds {[c.seed for c in cfgs]}: resumed from the checkpoint at "
          f"{done} frames, {cfgs[0].train.frames - done} to go", flush=True)
    return True


def train(cfg: RunConfig, design: AQCDesign, work_dir: Path | None = None, seeds: tuple[int, ...] | None = None,
          log_dirs: list[Path | None] | None = None, progress_bar: bool = True,
          stop_after_batches: int | None = None, on_checkpoint: Callable[[int], None] | None = None,
          on_batch: Callable[[int, Member], None] | None = None) -> list[TrainResult]:
    """Train the learner ``cfg.algo`` per ``cfg.train`` for every seed of ``seeds`` (default: the
    run's seed) at once, one stacked update (member s is its seed's training alone, restarting in
    its slot by :meth:`Progress.judge_attempt`; each keeps its best candidate over its attempts).
    Checkpoints go to ``work_dir/checkpoint.zip`` (resumed when ``train.resume``; a damaged one
    raises :class:`CheckpointDamaged`), none without ``work_dir``. ``log_dirs[s]``: member s's
    TensorBoard curves; ``stop_after_batches`` ends early (as an interruption would);
    ``on_batch(s, member)`` sees each batch's result."""
    t = cfg.train
    torch.set_num_threads(t.threads)
    cfgs = [dataclasses.replace(cfg, seed=s) for s in (seeds or (cfg.seed,))]
    members = [Member(c, design, Progress()) for c in cfgs]
    upd = learner(cfg).Update([mb.agent for mb in members], cfg)
    env, collector = _collector(cfg, design, members)
    collected = iter(collector)
    resumed_from = members[0].prog.frames if t.resume and work_dir and _resume(cfgs, design, members, upd, env,
                                                                                 work_dir) else None
    evaluator = SelectionEvaluator(cfg, design)  # one batched rollout evaluates every member
    n_state, S = len(cfg.x0[0]), len(members)
    loggers = [TensorboardLogger(exp_name="train", log_dir=str(d)) if d else None for d in log_dirs or [None] * S]
    bar = tqdm(total=t.frames, initial=members[0].prog.frames, unit="frame", mininterval=2.0,
               desc=cfg.algo.name.upper() + (f" ×{S}" if S > 1 else ""), disable=not progress_bar)
    K_g, start, t0 = design.K_g[0].flatten().tolist(), time.perf_counter(), members[0].prog.seconds
    while members[0].prog.frames < t.frames:
        batches, f0, n_upd = _collect(members, next(collected))
        losses = _update(members, upd, n_upd, t.batch_size)
        evaluate = members[0].prog.frames // t.eval_every > f0 // t.eval_every or members[0].prog.frames >= t.frames
        evs, evs_t = _evaluate(evaluator, upd, cfg) if evaluate else (None, None)
        restarts = []
        for s, mb in enumerate(members):
            mb.prog.updates += n_upd
            mb.prog.seconds = t0 + time.perf_counter() - start
            if _record(mb, batches[s], losses, s, evs and evs[s], evs_t and evs_t[s], n_state, loggers[s], K_g):
                restarts.append(s)
            if on_batch is not None:
                on_batch(s, mb)
        _restart(members, restarts, cfgs, design, upd, env)
        lead = members[0].prog
        bar.update(batches[0].numel())
        bar.set_postfix(all_stable=f"{sum(mb.prog.best.get('n_stable') == evaluator.n_rollouts for mb in members)}/{S}",
                        attempts=sum(mb.prog.attempt for mb in members))
        # (not at a restart: a restarted member's buffer is empty; a kill before the next checkpoint
        # resumes from the last one, which replays the same restart)
        due = lead.frames // t.checkpoint_every > f0 // t.checkpoint_every and lead.frames < t.frames
        if work_dir is not None and due and not restarts:
            _save(members, upd, Path(work_dir))
            if on_checkpoint:
                on_checkpoint(lead.batches)
        if stop_after_batches is not None and lead.batches >= stop_after_batches:
            break
    bar.close()
    collector.shutdown()
    _close(loggers)
    return [dataclasses.replace(mb.prog.result(mb.agent.actor(), K_g, n_state), ensemble_size=S,
                                resumed_from=resumed_from) for mb in members]


def _evaluate(evaluator: SelectionEvaluator, upd, cfg: RunConfig) -> tuple[list[dict], list[dict] | None]:
    """Every member's actor and (``train.eval_target``) its Polyak average, in one batched rollout
    of the 2S actors (the same numbers as two of S: each plant's arithmetic is its row's alone)."""
    t, online = cfg.train, upd.actor_params()
    target = upd.target_params() if t.eval_target else None
    params = online if target is None else {k: torch.cat([v, target[k]]) for k, v in online.items()}
    S = next(iter(online.values())).shape[0]
    evs = evaluator.many(stacked_policy(params, cfg.action_bound, t.obs_scale, key=obs_key(cfg)),
                         S if target is None else 2 * S)
    return evs[:S], None if target is None else evs[S:]


def _restart(members: list[Member], slots: list[int], cfgs: list[RunConfig], design: AQCDesign, upd,
             env: MembersEnv) -> None:
    """A fresh attempt in each of ``slots`` (networks, buffer, exploration, Adam state, the next
    attempt's seed, its plants); the other members go on."""
    for s in slots:
        members[s].prog.next_attempt()
        members[s] = Member(cfgs[s], design, members[s].prog)
        upd.adopt(s, members[s].agent)
        env.adopt(s, members[s].env)
        members[s].start()


def _close(loggers: list[TensorboardLogger | None]) -> None:
    for lg in loggers:
        if lg:
            lg.experiment.flush()


def _collect(members: list[Member], batch: TensorDictBase) -> tuple[list[TensorDictBase], int, int]:
    """One collector batch of every member's plants, member s's stored in its buffer → (the
    members' batches, the frames before them, the updates they earn: the same for every member)."""
    earned, batches = set(), list(batch.split(members[0].cfg.train.n_envs))
    for mb, b in zip(members, batches, strict=True):
        f0, n_upd = mb.prog.take_batch(mb.cfg, b, mb.buffer, mb.agent)
        earned.add(n_upd)
    if len(earned) > 1:  # a fresh attempt's buffer below one sample: not in lockstep any more
        raise RuntimeError(f"members earned different update counts {sorted(earned)}; "
                           "train.batch_size must not exceed one batch's frames")
    return batches, f0, n_upd


def _update(members: list[Member], upd, n_upd: int, batch_size: int) -> dict[str, torch.Tensor]:
    """``n_upd`` stacked updates, each member on its own sample → the last losses by name (S,)."""
    i0, losses, S = members[0].prog.updates, {}, len(members)
    columns = [mb.columns() for mb in members]  # the buffers do not change during these updates
    for j in range(n_upd):
        batch = members[0].new_batch(S, columns[0])
        for s, (mb, cols) in enumerate(zip(members, columns, strict=True)):
            mb.sample_into(batch, s, cols)
        losses.update(upd.update(batch, i0 + j, members))
    return losses


def _save(members: list[Member], upd, work_dir: Path) -> None:
    for mb in members:
        mb.prog.env_rng, mb.prog.rng, mb.prog.cuda_rng = _env_state(mb.env), mb.rng, mb.cuda_rng
    _checkpoint(members, upd).save(work_dir / CHECKPOINT_NAME)


def _record(mb: Member, batch: TensorDictBase, losses: dict, s: int, ev: dict | None, ev_t: dict | None,
            n_state: int, logger: TensorboardLogger | None, K_g: list[float]) -> bool:
    """Member s's curve row for a batch (its evaluations kept when best) → whether it restarts."""
    prog, t = mb.prog, mb.cfg.train
    ret, length, diverged = _episode_stats(batch)
    row = {"frames": prog.frames, "updates": prog.updates, "seconds": prog.seconds, "attempt": prog.attempt,
           "episode_return": ret, "episode_length": length, "diverged": diverged, "loss_value": math.nan,
           "loss_actor": math.nan, **{k: float(v[s]) for k, v in losses.items()},
           "noise_scale": mb.agent.noise_scale()}
    restart = False
    if ev is not None:
        row.update(prog.keep_best(ev, mb.agent.actor(), n_state))
        tails = [_nominal_tail(ev)]
        if ev_t is not None:  # the target actor (Polyak average), kept when it scores better
            prog.keep_best(ev_t, mb.agent.target_actor(), n_state, candidate="target")
            row.update(eval_target_n_stable=ev_t["n_stable"], eval_target_worst_tail=ev_t["worst_tail"])
            tails.append(_nominal_tail(ev_t))
        restart = prog.judge_attempt(t, min(tails))
    prog.curve.append(row)
    if logger:
        _log_row(logger, row, K_g)
    return restart


def _finite(v) -> bool:
    return v is not None and math.isfinite(v)  # a curve read back from JSON has null for NaN


def _log_row(logger: TensorboardLogger, row: dict, K_g: list[float]) -> None:
    step = row["frames"]
    for key in ("episode_return", "episode_length", "diverged", "loss_value", "loss_actor", "noise_scale",
                "loss_alpha", "alpha"):
        if key in row and _finite(row[key]):
            logger.log_scalar(f"train/{key}", row[key], step=step)
    logger.log_scalar("train/fps", row["frames"] / max(row["seconds"], 1e-9), step=step)
    if "eval_stable_fraction" in row:
        for key in ("stable_fraction", "worst_tail", "iae"):
            val = row[f"eval_{key}"]
            if _finite(val):
                logger.log_scalar(f"eval/{key}", val, step=step)
        logger.log_scalar("policy/mu0", row["mu0"][0], step=step)
        for i, (j, k) in enumerate(zip(row["J0"], K_g, strict=True)):
            logger.log_scalar(f"policy/J0_{i + 1}", j, step=step)
            logger.log_scalar(f"policy/K_g_{i + 1}", k, step=step)


def log_curve(curve: list[dict], K_g: list[float], log_dir: Path) -> None:
    """A stored training curve (a cache entry's ``curve.json``) into TensorBoard under
    ``log_dir/train``, with the tags and steps the training itself logs."""
    logger = TensorboardLogger(exp_name="train", log_dir=str(log_dir))
    for row in curve:
        _log_row(logger, row, K_g)
    logger.experiment.flush()


def untrained_actor(cfg: RunConfig, n: int = 2, m: int = 1) -> Actor:
    """DDPG's actor as initialised from ``cfg.seed`` (the baseline a trained one must beat)."""
    torch.manual_seed(cfg.seed)
    return make_actor(dataclasses.replace(cfg, device="cpu"), n, m)
