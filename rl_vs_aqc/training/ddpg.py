"""DDPG on the nominal quantized plant (SPEC §4, Alg. 2), built from TorchRL's parts:
``Collector`` over a batched :class:`QuantizedPlantEnv`, Ornstein–Uhlenbeck exploration reset at
episode starts (``InitTracker``), a ``TensorDictReplayBuffer``, ``DDPGLoss`` with TD(0) targets
(bootstrapping on ``("next", "terminated")``: divergence terminates, the horizon truncates),
``SoftUpdate`` and two Adam optimizers.

Each collector batch is one episode of every training plant (``reset_at_each_iter``), so a
checkpoint at a batch boundary (``torchrl.checkpoint``: networks, optimizers, buffer, RNG states,
progress) holds the whole training state and ``train.resume=true`` continues exactly.
Every ``train.eval_every`` frames the actor is evaluated frozen and noise-free on the nominal plant
from the test initial states; the best policy is kept (the final one may have drifted).
"""

from __future__ import annotations

import copy
import dataclasses
import math
import time
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from torchrl.checkpoint import Checkpoint, CheckpointError, GlobalRNGState
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers import RandomSampler
from torchrl.modules import OrnsteinUhlenbeckProcessModule, ValueOperator
from torchrl.objectives import DDPGLoss, SoftUpdate, ValueEstimators
from torchrl.record.loggers import TensorboardLogger
from tqdm import tqdm

from rl_vs_aqc.config import RunConfig, TrainConfig
from rl_vs_aqc.controllers.ddpg import DDPGPolicy
from rl_vs_aqc.controllers.ddpg_nets import Actor, Critic, policy_at_origin
from rl_vs_aqc.design import AQCDesign
from rl_vs_aqc.envs.build import make_env, make_plants, make_train_env
from rl_vs_aqc.evaluation.grid import make_grid
from rl_vs_aqc.evaluation.rollout import METRIC_KEYS, rollout
from rl_vs_aqc.training.fast_update import FastDDPGUpdate
from rl_vs_aqc.verdicts import rollout_metrics, tail_length

CHECKPOINT_NAME = "checkpoint.zip"
BUFFER_KEYS = ("observation", "action", ("next", "observation"), ("next", "reward"),
               ("next", "done"), ("next", "terminated"))


class CheckpointDamaged(RuntimeError):
    """A training checkpoint that fails its integrity checks; it is never loaded."""


# ------------------------------------------------------------------ factories
def make_ddpg_agent(t: TrainConfig, n: int, m: int) -> tuple[TensorDictModule, ValueOperator]:
    """Actor and critic of SPEC §4 as tensordict modules."""
    actor = TensorDictModule(Actor(n, m, u_max=t.u_max, obs_scale=t.obs_scale, last_init=t.last_init),
                             in_keys=["observation"], out_keys=["action"])
    critic = ValueOperator(Critic(n, m, u_max=t.u_max, obs_scale=t.obs_scale),
                           in_keys=["observation", "action"])
    return actor, critic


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


def make_updater(t: TrainConfig, loss: DDPGLoss, target: SoftUpdate, actor_opt, critic_opt
                 ) -> Callable[[TensorDictBase], tuple[torch.Tensor, torch.Tensor]]:
    """One DDPG update of a sampled batch → (loss_value, loss_actor). ``train.update="stock"``:
    ``DDPGLoss`` + optimizers + ``SoftUpdate`` as in torchrl's sota DDPG; ``"fast"``: the same
    mathematics on plain tensors (:class:`FastDDPGUpdate`), identical results, about 2× faster."""
    if t.update == "fast":
        return FastDDPGUpdate(loss, actor_opt, critic_opt, t.gamma, t.tau).update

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


def make_replay_buffer(t: TrainConfig) -> TensorDictReplayBuffer:
    return TensorDictReplayBuffer(storage=LazyTensorStorage(t.buffer_size), sampler=RandomSampler(),
                                  batch_size=t.batch_size)


# ------------------------------------------------------------------ evaluation
class NominalEvaluator:
    """Noise-free rollouts of an actor on the nominal plant (η ≡ 1, no switch) from the test x0."""

    def __init__(self, cfg: RunConfig, design: AQCDesign):
        p = cfg.plant
        self.cfg = dataclasses.replace(cfg, plant=p.without_switch())
        H = cfg.eval.horizon
        self.grid = make_grid([math.nan if p.explicit else p.alpha1], [0.0], [H + 1],
                              [list(v) for v in cfg.x0], 1)
        self.plants = make_plants(self.cfg, self.grid)
        self.design = design

    def __call__(self, actor: Actor) -> dict[str, float]:
        return self.many(DDPGPolicy(copy.deepcopy(actor).float()), 1)[0]

    def many(self, policy: TensorDictModuleBase, members: int) -> list[dict[str, float]]:
        """``policy`` acting on ``members`` copies of the test plants at once (member-major: member s
        holds plants s·n_x0 … (s+1)·n_x0 − 1); one evaluation per member."""
        grid, plants = self.grid, self.plants
        if members > 1:
            grid = grid.subset(torch.arange(len(grid)).repeat(members))
            plants = make_plants(self.cfg, grid)
        env = make_env(self.cfg, grid, plants, self.design, "ddpg")
        traj = rollout(env, policy, self.cfg.eval.horizon, keep=METRIC_KEYS)
        ev = self.cfg.eval
        m = rollout_metrics(traj["x"], traj["v"], traj["eta"], traj["sector_violation"], traj["m2"],
                            traj["ctrl_on"], traj["diverged"], tol=ev.tol, x_div=ev.x_div,
                            tail_fraction=ev.tail_fraction)
        norms = traj["x"].norm(dim=-1).nan_to_num(math.inf)
        tails = norms[:, -tail_length(ev.horizon, ev.tail_fraction):].amax(1)
        n0, out = len(self.grid), []
        for s in range(members):
            sl = slice(s * n0, (s + 1) * n0)
            stable = m["stable"][sl]
            out.append({"n_stable": int(stable.sum()), "stable_fraction": float(stable.double().mean()),
                        "worst_tail": float(tails[sl].max()), "iae": float(m["iae"][sl].sum())})
        return out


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
    env_rng: torch.Tensor | None = None

    def state_dict(self) -> dict:
        return dict(self.__dict__)

    def load_state_dict(self, state: dict) -> None:
        self.__dict__.update(state)

    def take_batch(self, t: TrainConfig, batch: TensorDictBase, buffer: TensorDictReplayBuffer,
                   exploration: TensorDictSequential) -> tuple[int, int]:
        """Count a collected batch, step the noise schedule and store its transitions (mirrored too
        with ``train.mirror``); returns the frames before it and the updates it earns."""
        f0 = self.frames
        self.frames += batch.numel()
        self.batches += 1
        if t.noise_decay_frames:
            exploration[-1].step(batch.numel())
        data = batch.reshape(-1).select(*BUFFER_KEYS)
        buffer.extend(torch.cat([data, mirrored(data)]) if t.mirror else data)
        if self.frames > t.learning_starts and len(buffer) >= t.batch_size:
            return f0, int(round(batch.numel() * t.updates_per_frame))
        return f0, 0

    def evaluate(self, ev: dict[str, float], actor: Actor) -> dict:
        """Keep ``actor`` if its evaluation ``ev`` is the best so far; returns the curve's fields
        (the evaluation, μ(0) and ∂μ/∂x(0))."""
        mu0, J0 = policy_at_origin(actor)
        if not self.best or eval_score(ev) > eval_score(self.best):
            self.best = {**ev, "frames": self.frames}
            self.best_actor = copy.deepcopy(actor.state_dict())
        return {**{f"eval_{k}": v for k, v in ev.items()}, "mu0": mu0.flatten().tolist(),
                "J0": J0.flatten().tolist()}

    def result(self, t: TrainConfig, actor: Actor, K_g: list[float]) -> TrainResult:
        """The kept actor (the current one if none was evaluated) as the training's result."""
        n, m = actor.hidden.in_features, actor.out.out_features
        best = Actor(n, m, u_max=t.u_max, obs_scale=t.obs_scale, last_init=None)
        best.load_state_dict(self.best_actor or actor.state_dict())
        mu0, J0 = policy_at_origin(best)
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


def mirrored(data: TensorDictBase) -> TensorDictBase:
    """The transitions reflected through the origin, (−x, −u, r, −x′, d): exact samples of the same
    MDP, since the plant is linear, q is odd (q(−u) = −q(u)), the level rules depend on x and u only
    through quadratic forms, and the reward depends on ‖x′‖ only."""
    out = data.clone()
    for key in ("observation", "action", ("next", "observation")):
        out.set(key, -data.get(key))
    return out


def _episode_stats(batch: TensorDictBase) -> tuple[float, float, int]:
    """Mean return and length of the trajectories in a batch, and how many diverged (T_h)."""
    ids = batch["collector", "traj_ids"].reshape(-1)
    ids = ids - ids.min()
    r = batch["next", "reward"].reshape(-1).double()
    ret = torch.zeros(int(ids.max()) + 1, dtype=torch.float64).index_add_(0, ids, r)
    length = torch.bincount(ids).double()
    keep = length > 0
    return float(ret[keep].mean()), float(length[keep].mean()), int(batch["next", "terminated"].sum())


def train_ddpg(cfg: RunConfig, design: AQCDesign, work_dir: Path, log_dir: Path | None = None,
               progress_bar: bool = True, stop_after_batches: int | None = None,
               on_checkpoint: Callable[[int], None] | None = None,
               on_batch: Callable[[Progress, DDPGLoss], None] | None = None) -> TrainResult:
    """Train DDPG per ``cfg.train``; checkpoints go to ``work_dir/checkpoint.zip`` (resumed when
    ``train.resume``; a damaged one raises :class:`CheckpointDamaged`). ``stop_after_batches``
    ends early (as an interruption would); ``on_batch(progress, loss)`` sees each batch's result."""
    t = cfg.train
    torch.set_num_threads(t.threads)
    torch.manual_seed(cfg.seed)
    env = make_train_env(cfg, design)
    n, m = env.observation_spec["observation"].shape[-1], env.action_spec.shape[-1]
    actor, critic = make_ddpg_agent(t, n, m)
    exploration = make_exploration(t, actor, env.action_spec)
    loss, target = make_loss_module(t, actor, critic)
    actor_opt, critic_opt = make_optimizers(t, loss)
    buffer = make_replay_buffer(t)
    update = make_updater(t, loss, target, actor_opt, critic_opt)
    prog = Progress()
    evaluator = NominalEvaluator(cfg, design)
    # one ZIP archive, written to a temporary name and renamed: a reader sees a whole checkpoint or
    # none, and the archive's CRC-32s catch a damaged one
    ckpt = Checkpoint(format="archive", loss=loss, exploration=exploration, actor_opt=actor_opt,
                      critic_opt=critic_opt, buffer=buffer, rng=GlobalRNGState(), progress=prog)
    ckpt_path = Path(work_dir) / CHECKPOINT_NAME
    resumed_rng = None
    source = ckpt_path
    if t.resume and not ckpt_path.exists():
        # killed inside torchrl's publish (old file moved aside, new one not yet renamed in)
        backups = sorted(Path(work_dir).glob(f".{CHECKPOINT_NAME}.backup-*"), key=lambda p: p.stat().st_mtime)
        source = backups[-1] if backups else ckpt_path
    if t.resume and source.exists():
        try:
            ckpt.load(source)
        except (CheckpointError, zipfile.BadZipFile, OSError, RuntimeError, ValueError, KeyError) as e:
            raise CheckpointDamaged(f"checkpoint {source} is damaged and was not loaded ({e}); "
                                    "delete it to train from the start") from None
        resumed_rng = GlobalRNGState().state_dict()  # as restored from the checkpoint
    frames_per_batch = t.n_envs * t.episode_len
    remaining = max(t.frames - prog.frames, 0)
    logger = TensorboardLogger(exp_name="train", log_dir=str(log_dir)) if log_dir else None
    K_g = design.K_g[0].flatten().tolist()
    bar = tqdm(total=t.frames, initial=prog.frames, unit="frame", desc="DDPG", disable=not progress_bar,
               mininterval=2.0)
    if remaining > 0:
        collector = Collector(env, exploration, frames_per_batch=frames_per_batch,
                              total_frames=math.ceil(remaining / frames_per_batch) * frames_per_batch,
                              reset_at_each_iter=True, auto_register_policy_transforms=False)
        if resumed_rng is not None:
            # the collector's start-up drew from the RNGs; resume from the checkpoint's states
            GlobalRNGState().load_state_dict(resumed_rng)
            env.base_env._gen.set_state(prog.env_rng)
        start = time.perf_counter()
        t0 = prog.seconds
        for batch in collector:
            f0, n_upd = prog.take_batch(t, batch, buffer, exploration)
            lv = la = math.nan
            for _ in range(n_upd):
                lv, la = update(buffer.sample())
            if n_upd:
                lv, la = float(lv), float(la)
            prog.updates += n_upd
            if on_batch is not None:
                on_batch(prog, loss)
            prog.seconds = t0 + time.perf_counter() - start
            ret, length, diverged = _episode_stats(batch)
            row = {"frames": prog.frames, "updates": prog.updates, "seconds": prog.seconds,
                   "episode_return": ret, "episode_length": length, "diverged": diverged,
                   "loss_value": lv, "loss_actor": la,
                   "noise_scale": float(exploration[-1].eps) * t.noise_sigma}
            if prog.frames // t.eval_every > f0 // t.eval_every or prog.frames >= t.frames:
                row.update(prog.evaluate(evaluator(actor.module), actor.module))
            prog.curve.append(row)
            if logger:
                _log_row(logger, row, K_g)
            bar.update(batch.numel())
            bar.set_postfix(ret=f"{ret:.0f}", best_tail=f"{prog.best.get('worst_tail', math.nan):.3g}")
            if prog.frames // t.checkpoint_every > f0 // t.checkpoint_every and prog.frames < t.frames:
                prog.env_rng = env.base_env._gen.get_state()
                ckpt.save(ckpt_path)
                if on_checkpoint:
                    on_checkpoint(prog.batches)
            if stop_after_batches is not None and prog.batches >= stop_after_batches:
                break
        collector.shutdown()
    bar.close()
    if logger:
        logger.experiment.flush()
    return prog.result(t, actor.module, K_g)


def _log_row(logger: TensorboardLogger, row: dict, K_g: list[float]) -> None:
    step = row["frames"]
    for key in ("episode_return", "episode_length", "diverged", "loss_value", "loss_actor", "noise_scale"):
        if math.isfinite(row[key]):
            logger.log_scalar(f"train/{key}", row[key], step=step)
    logger.log_scalar("train/fps", row["frames"] / max(row["seconds"], 1e-9), step=step)
    if "eval_stable_fraction" in row:
        for key in ("stable_fraction", "worst_tail", "iae"):
            val = row[f"eval_{key}"]
            if math.isfinite(val):
                logger.log_scalar(f"eval/{key}", val, step=step)
        logger.log_scalar("policy/mu0", row["mu0"][0], step=step)
        for i, (j, k) in enumerate(zip(row["J0"], K_g, strict=True)):
            logger.log_scalar(f"policy/J0_{i + 1}", j, step=step)
            logger.log_scalar(f"policy/K_g_{i + 1}", k, step=step)


def untrained_actor(cfg: RunConfig, n: int = 2, m: int = 1) -> Actor:
    """The actor as initialised from ``cfg.seed`` (the baseline a trained one must beat)."""
    torch.manual_seed(cfg.seed)
    actor, _ = make_ddpg_agent(cfg.train, n, m)
    return actor.module
