"""Validated run configuration: Hydra's composed config → frozen dataclasses.

Every check raises :class:`ConfigError` with one line naming the key, the value and what is
allowed; the entry point prints that line and exits with code 2 before anything is written.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from hydra.core.config_store import ConfigStore
from omegaconf import OmegaConf

from rl_vs_aqc.plant import second_order
from rl_vs_aqc.quantizer import sector_levels
from rl_vs_aqc.sb3 import PREFIX as SB3_PREFIX

CONF = Path(__file__).resolve().parents[2] / "conf"   # the package's Hydra config tree
MODEL_CONTROLLERS = ("aqc", "ac")      # every other controller is a learner: conf/algo/<name>.yaml
CHANNEL_MODELS = ("bernoulli", "gilbert_elliott")
LEVEL_RULES = ("auto", "trajectory", "fixed")
PAPER_EXPERIMENTS = ("fig5", "fig6", "table1", "sensitivity")   # make report
EXPERIMENTS = (*PAPER_EXPERIMENTS, "learners")  # learners: python report.py experiment=learners
AUTO_TRAJECTORIES = 10_000  # eval.trajectories=auto keeps them for runs of at most this many rollouts
AUTO_FUSED = 20_000  # eval.fused=auto runs AQC or AC through the fused step from this many rollouts


def evaluated_runs(controllers: tuple[str, ...], n_train_seeds: int) -> int:
    """How many evaluations of the grid a run makes: one per controller, a learner once per training seed."""
    return sum(n_train_seeds if is_learner(c) else 1 for c in controllers)


def is_learner(controller: str) -> bool:
    """Whether ``controller`` is a trained one (its settings in the ``algo`` group), not AQC or AC."""
    return controller not in MODEL_CONTROLLERS


def learner_names() -> tuple[str, ...]:
    """The learners of the package's ``conf/algo/`` (a search path may add more)."""
    return tuple(sorted(p.stem for p in (CONF / "algo").glob("*.yaml")))


class ConfigError(ValueError):
    """A configuration value that is not allowed: ``key=value: what is allowed``."""

    def __init__(self, key: str, value: Any, allowed: str):
        self.key, self.value, self.allowed = key, value, allowed
        super().__init__(f"{key}={value!r}: {allowed}")


@dataclass(frozen=True)
class PlantConfig:
    """Nominal (α1, β1, b1) and perturbed (α2 from the grid, β2, b2) instances of
    (eq:simulation_system), or explicit matrices A, B, A_w, B_w (then the α2 axis is unused)."""

    alpha1: float = 1.5
    beta1: float = -0.5
    b1: float = 0.4
    beta2: float = -0.5
    b2: float = 0.4
    A: list | None = None
    B: list | None = None
    A_w: list | None = None
    B_w: list | None = None

    @property
    def explicit(self) -> bool:
        return self.A is not None

    def without_switch(self) -> PlantConfig:
        """The perturbed plant made the nominal one (explicit: no A_w, B_w; else β2 = β1, b2 = b1,
        and the grid's α2 must be α1)."""
        return (dataclasses.replace(self, A_w=None, B_w=None) if self.explicit
                else dataclasses.replace(self, beta2=self.beta1, b2=self.b1))


@dataclass(frozen=True)
class ChannelConfig:
    model: str = "bernoulli"
    burst_len: float = 4.0


@dataclass(frozen=True)
class QuantizerConfig:
    a_hat: float = 3.0
    mu: float = 1.3
    m_phi: float = 10.0
    j_min: int = -30
    rule: str = "auto"
    fixed_m2: float | None = None
    enabled: bool = True      # false: no quantizer in the evaluation, v = u (AQC's law is then AC's)


@dataclass(frozen=True)
class ControllerConfig:
    """The AQC/AC design (Theorem 1): γ, Q (m×m), R (n×n; identity if null), K0 (m×n; zeros)."""

    gamma: float = 0.5
    Q: list | None = None
    R: list | None = None
    K0: list | None = None
    k_on: int = 1


@dataclass(frozen=True)
class EvalConfig:
    horizon: int = 300
    n_seeds: int = 1
    tol: float = 0.1
    x_div: float = 1e6
    tail_fraction: float = 0.1
    tb_traces: int = 6
    trajectories: bool | str = "auto"  # save trajectories.pt (every rollout); false: only what the metrics
    #                                    need; auto: true up to AUTO_TRAJECTORIES rollouts
    chunk: int = 32768            # plants rolled out at once (0: the whole grid); memory is bounded by it
    shard: list | None = None     # [i, n]: only the i-th of n disjoint, balanced parts of the grid
    fused: bool | str = "auto"    # AQC/AC through the fused C++ step (same records); auto: from
    #                               AUTO_FUSED rollouts a controller, when trajectories are not kept


@dataclass(frozen=True)
class TrainConfig:
    """DDPG training (SPEC §4). The paper fixes the networks, the learning rates and the discount;
    the rest are this project's measured choices (see conf/train/*.yaml)."""

    preset: str = "quick"
    frames: int = 80_000           # environment steps in all
    n_envs: int = 8                # training plants stepped together
    episode_len: int = 200         # T: steps before truncation
    batch_size: int = 256
    buffer_size: int = 1_000_000
    updates_per_frame: float = 1.0
    learning_starts: int = 0       # frames collected before the first update
    lr_actor: float = 1e-4
    lr_critic: float = 1e-3
    gamma: float = 0.9
    tau: float = 1e-3
    noise_theta: float = 0.15
    noise_sigma: float = 0.3
    noise_decay_frames: int = 0    # 0: constant noise; else linear decay of the scale to noise_end
    noise_end: float = 1.0
    u_max: float = 100.0           # action bound |u_r| ≤ 𝒜_φ = 100 (paper)
    obs_scale: float = 0.1
    last_init: float = 3e-3
    T_h: float = 20.0
    psi: float = 0.1
    x0_low: float = -2.0
    x0_high: float = 2.0
    mirror: bool = True            # also store each transition reflected through the origin
    eval_every: int = 2_000        # frames between noise-free evaluations (the best is kept)
    checkpoint_every: int = 16_000
    resume: bool = False
    threads: int = 1
    jobs: int = 0                  # processes that train missing seeds at once (0: one per usable core)
    ensemble: bool = False         # train missing seeds together in one process (stacked, one update)
    alpha2: list | None = None     # [lo, hi]: each episode switches to α2 ~ U[lo, hi] at t_d ~ U{10..30}
    p_bar: list | None = None      # [lo, hi]: packet loss in training, p̄ ~ U[lo, hi] per episode
    observe_ack: bool = False      # the learner also observes the last ack η(k−1) and applied input
    restart_at: int = 24_000       # frames after which a hopeless attempt restarts (0: never)
    restart_tail: float = 1.0      # hopeless: three evaluations in a row left an x0's tail above this
    attempts: int = 3              # attempts at most (fresh networks and seed each), within train.frames
    eval_target: bool = True       # also evaluate (and maybe keep) the target actor, the Polyak average
    selection_states: int = 8      # keep-best and restart rule judge a policy from this many held-out x0 ...
    selection_seed: int = 7919     # ... a Latin hypercube of the training box drawn with this seed, not the test x0


@dataclass(frozen=True)
class AlgoConfig:
    """The settings every learner has: the base of each learner's own settings dataclass, which
    its module defines beside its ``build`` and ``Update`` and its ``conf/algo/<name>.yaml`` names
    with Hydra's ``_target_``. The fields have types, no defaults: the yaml is the one home of a
    learner's values (a key it lacks is an error naming it)."""

    name: str
    updates_per_frame: float | None   # null: train.updates_per_frame
    quick_frames: int                 # the quick preset's train.frames for this learner
    quick_restart_at: int             # and its train.restart_at

    def check(self) -> None:
        """What the fields' types cannot say (ranges, relations): ``ConfigError`` naming the key."""
        if self.updates_per_frame is not None and _number("algo.updates_per_frame", self.updates_per_frame) <= 0:
            raise ConfigError("algo.updates_per_frame", self.updates_per_frame, "must be > 0 (or null)")
        for key in ("quick_frames", "quick_restart_at"):
            if _integer(f"algo.{key}", getattr(self, key)) < 0:
                raise ConfigError(f"algo.{key}", getattr(self, key), "must be an integer ≥ 0")


@dataclass(frozen=True)
class RunConfig:
    scenario: str
    controllers: tuple[str, ...]
    seed: int
    p_bar: tuple[float, ...]
    alpha2: tuple[float, ...]
    t_d: tuple[int, ...]
    x0: tuple[tuple[float, ...], ...]
    plant: PlantConfig = field(default_factory=PlantConfig)
    channel: ChannelConfig = field(default_factory=ChannelConfig)
    quantizer: QuantizerConfig = field(default_factory=QuantizerConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    algo: AlgoConfig = field(default_factory=lambda: load_algo("ddpg"))   # the learner of ``algo=`` (conf/algo/)
    policy: str | None = None
    policy_cache: str = "outputs/policies"
    seeds: tuple[int, ...] = ()        # every learner's training seeds evaluated (empty: the run's seed)
    experiment: str | None = None      # fig5 | fig6 | table1 | sensitivity | learners: the report artefacts
    certify: bool = False              # stability certificates in metrics.json (rl_vs_aqc/run/certify.py)
    sb3: str | None = None             # policy=sb3:PATH: a Stable-Baselines3 model, evaluated as controller "sb3"
    sb3_trusted: bool = False          # true: load it with SB3's own load, which unpickles it (runs its code)

    def trains(self, controller: str) -> bool:
        """Whether ``controller`` is one of this run's learners (its ``algo=`` or a learner of its
        scenario), not AQC, AC or a policy handed in beside them (``policy=sb3:…``, the API's)."""
        return is_learner(controller) and controller in (*self.controllers, self.algo.name)

    @property
    def train_seeds(self) -> tuple[int, ...]:
        """The learners' training seeds this run evaluates."""
        return self.seeds or (self.seed,)

    def for_learner(self, name: str) -> RunConfig:
        """This config with ``algo`` set to learner ``name``: the ``algo=`` group's settings when it
        names that learner, else the learner's own ``conf/algo/<name>.yaml``."""
        if self.algo.name == name:
            return self
        algo, t = load_algo(name), self.train
        if t.preset == "quick" and (t.frames, t.restart_at) == (self.algo.quick_frames, self.algo.quick_restart_at):
            # the quick preset's length and restart horizon are the learner's own, unless overridden
            t = dataclasses.replace(t, frames=algo.quick_frames, restart_at=algo.quick_restart_at)
        return dataclasses.replace(self, algo=algo, train=t)


# ---------------------------------------------------------------------- schemas
SCHEMAS = {"plant": PlantConfig, "channel": ChannelConfig, "quantizer": QuantizerConfig,
           "controller": ControllerConfig, "eval": EvalConfig, "train": TrainConfig}


def _mutable(cls: type) -> type:
    """The same fields and defaults in a non-frozen dataclass (Hydra composes into its schema)."""
    return dataclasses.make_dataclass(
        f"{cls.__name__}Schema", [(f.name, f.type, dataclasses.field(default=f.default))
                                  for f in dataclasses.fields(cls)])


def register_schemas() -> None:
    """Store each group's dataclass in Hydra's ConfigStore as ``<group>/schema``; every yaml of the
    group lists it first in its defaults, so Hydra rejects unknown keys and wrong types."""
    cs = ConfigStore.instance()
    for group, node in SCHEMAS.items():
        cs.store(group=group, name="schema", node=_mutable(node))


register_schemas()


def run_name(scenario: str, p_bar: Any, seed: Any) -> str:
    """A run's readable directory name: ``<scenario>_p<p̄>_s<seed>`` (p̄ list joined by '-')."""
    items = list(p_bar) if isinstance(p_bar, Sequence) and not isinstance(p_bar, str) else [p_bar]
    return f"{scenario}_p{'-'.join(f'{p:g}' if isinstance(p, (int, float)) else str(p) for p in items)}_s{seed}"


if not OmegaConf.has_resolver("run_name"):
    OmegaConf.register_new_resolver("run_name", run_name)


# ---------------------------------------------------------------------- checks
def _number(key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(key, value, "must be a finite number")
    return float(value)


def _integer(key: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int) and not (
            isinstance(value, float) and value.is_integer()):
        raise ConfigError(key, value, "must be an integer")
    return int(value)


def _axis(key: str, value: Any) -> list:
    """A number or a list of numbers (a grid axis)."""
    items = list(value) if isinstance(value, Sequence) and not isinstance(value, str) else [value]
    if not items:
        raise ConfigError(key, value, "must be a number or a non-empty list of numbers")
    return items


def _matrix(key: str, value: Any, shape: tuple[int, int] | None = None) -> torch.Tensor:
    try:
        t = torch.tensor(value, dtype=torch.float64)
    except (TypeError, ValueError) as e:
        raise ConfigError(key, value, "must be a matrix (a list of equal-length rows)") from e
    if t.dim() != 2 or (shape is not None and tuple(t.shape) != shape):
        want = f"a {shape[0]}×{shape[1]} matrix" if shape else "a matrix (list of rows)"
        raise ConfigError(key, value, f"must be {want}")
    if not torch.isfinite(t).all():
        raise ConfigError(key, value, "must have finite entries")
    return t


def _plant_dims(p: PlantConfig) -> tuple[int, int]:
    if not p.explicit:
        return 2, 1
    A = _matrix("plant.A", p.A)
    n = A.shape[0]
    if A.shape != (n, n):
        raise ConfigError("plant.A", p.A, "must be square")
    if p.B is None:
        raise ConfigError("plant.B", None, f"must be given (an {n}×m matrix) with plant.A")
    B = _matrix("plant.B", p.B)
    m = B.shape[1]
    _matrix("plant.B", p.B, (n, m))
    if torch.linalg.matrix_rank(B) < m:
        raise ConfigError("plant.B", p.B, "must have full column rank")
    for key, val, shape in (("plant.A_w", p.A_w, (n, n)), ("plant.B_w", p.B_w, (n, m))):
        if val is not None:
            _matrix(key, val, shape)
    return n, m


def _stabilizable(A: torch.Tensor, B: torch.Tensor) -> bool:
    """PBH test: rank [A − λI, B] = n for every eigenvalue with |λ| ≥ 1."""
    n = A.shape[0]
    for lam in torch.linalg.eigvals(A):
        if abs(lam) >= 1 - 1e-12:
            M = torch.cat([A.to(torch.complex128) - lam * torch.eye(n, dtype=torch.complex128),
                           B.to(torch.complex128)], dim=1)
            if torch.linalg.matrix_rank(M) < n:
                return False
    return True


def validate(cfg: dict) -> RunConfig:
    """Check a plain-dict config (``OmegaConf.to_container(cfg, resolve=True)``)."""
    sc = cfg.get("scenario") or {}
    controllers = tuple(sc.get("controllers", ["aqc"]))
    known = {*learner_names(), (cfg.get("algo") or {}).get("name")} - {None}  # conf/algo/ and this run's algo=
    for c in controllers:
        if is_learner(c) and c not in known:
            raise ConfigError("scenario.controllers", c, f"each must be one of {', '.join(MODEL_CONTROLLERS)} or a "
                              f"learner ({', '.join(sorted(known))}, or any algo=<name> of the search path)")

    plant = PlantConfig(**(cfg.get("plant") or {}))
    channel = ChannelConfig(**(cfg.get("channel") or {}))
    quant = QuantizerConfig(**(cfg.get("quantizer") or {}))
    ctrl = ControllerConfig(**(cfg.get("controller") or {}))
    ev = EvalConfig(**(cfg.get("eval") or {}))

    seed = _integer("seed", cfg.get("seed", 0))
    horizon = _integer("eval.horizon", ev.horizon)
    if horizon <= 0:
        raise ConfigError("eval.horizon", ev.horizon, "must be a positive integer")
    n_seeds = _integer("eval.n_seeds", ev.n_seeds)
    if n_seeds < 1:
        raise ConfigError("eval.n_seeds", ev.n_seeds, "must be an integer ≥ 1")
    if _number("eval.tol", ev.tol) <= 0:
        raise ConfigError("eval.tol", ev.tol, "must be > 0")
    if _number("eval.x_div", ev.x_div) <= ev.tol:
        raise ConfigError("eval.x_div", ev.x_div, "must exceed eval.tol")
    if not 0 < _number("eval.tail_fraction", ev.tail_fraction) <= 1:
        raise ConfigError("eval.tail_fraction", ev.tail_fraction, "must lie in (0, 1]")
    if _integer("eval.tb_traces", ev.tb_traces) < 0:
        raise ConfigError("eval.tb_traces", ev.tb_traces, "must be an integer ≥ 0")
    seeds = cfg.get("seeds")
    if cfg.get("ddpg_seeds") is not None:  # the old name, read as seeds
        if seeds is not None:
            raise ConfigError("ddpg_seeds", cfg["ddpg_seeds"], "is the old name of seeds: give seeds alone")
        seeds = cfg["ddpg_seeds"]
        print(f"notice: ddpg_seeds is now seeds (every learner's training seeds): read as seeds={seeds}",
              file=sys.stderr)
    seeds = () if seeds is None else tuple(_integer("seeds", s) for s in _axis("seeds", seeds))
    if len(set(seeds)) != len(seeds):
        raise ConfigError("seeds", list(seeds), "must not repeat a seed")
    sb3_policy = str(cfg.get("policy")).startswith(SB3_PREFIX)  # policy=sb3:PATH is not a learner's policy
    if cfg.get("policy") is not None and not sb3_policy and len(seeds) > 1:
        raise ConfigError("seeds", list(seeds), "must hold at most one seed when policy= names "
                          "the policy (set seeds=null)")
    certify, sb3_trusted = cfg.get("certify", False), cfg.get("sb3_trusted", False)
    for key, flag in (("certify", certify), ("sb3_trusted", sb3_trusted)):
        if not isinstance(flag, bool):
            raise ConfigError(key, flag, "must be true or false")
    experiment = cfg.get("experiment")
    if experiment is not None and experiment not in EXPERIMENTS:
        raise ConfigError("experiment", experiment, f"must be one of {', '.join(EXPERIMENTS)} (or null)")

    p_bar = [_number("p_bar", p) for p in _axis("p_bar", cfg.get("p_bar", 0.0))]
    for p in p_bar:
        if not 0.0 <= p < 1.0:
            raise ConfigError("p_bar", p, "must lie in [0, 1)")
    t_d = []
    for t in _axis("t_d", cfg.get("t_d", [10])):
        ti = _integer("t_d", t)
        if ti < 0:
            raise ConfigError("t_d", t, "must be a non-negative integer (a step index)")
        if ti >= horizon:
            raise ConfigError("t_d", t, f"must be below eval.horizon={horizon}")
        t_d.append(ti)
    alpha2 = [_number("alpha2", a) for a in _axis("alpha2", cfg.get("alpha2", 2.0))]

    n, m = _plant_dims(plant)
    x0_raw = cfg.get("x0")
    x0_items = _axis("x0", x0_raw)
    if x0_items and not isinstance(x0_items[0], Sequence):
        x0_items = [x0_items]  # a single vector
    x0 = []
    for v in x0_items:
        if not isinstance(v, Sequence) or len(v) != n:
            raise ConfigError("x0", v, f"each initial state must be a list of {n} numbers")
        x0.append(tuple(_number("x0", c) for c in v))

    if channel.model not in CHANNEL_MODELS:
        raise ConfigError("channel.model", channel.model, f"must be one of {', '.join(CHANNEL_MODELS)}")
    if _number("channel.burst_len", channel.burst_len) < 1:
        raise ConfigError("channel.burst_len", channel.burst_len, "must be ≥ 1 (steps)")
    if channel.model == "gilbert_elliott":
        need = max(p / (1 - p) for p in p_bar)
        if channel.burst_len < need:
            raise ConfigError("channel.burst_len", channel.burst_len,
                              f"must be ≥ p̄/(1−p̄) = {need:.3g} for p_bar up to {max(p_bar)}")

    if _number("quantizer.m_phi", quant.m_phi) <= 1:
        raise ConfigError("quantizer.m_phi", quant.m_phi, "must be > 1")
    if _number("quantizer.a_hat", quant.a_hat) <= 0:
        raise ConfigError("quantizer.a_hat", quant.a_hat, "must be > 0")
    mu = _number("quantizer.mu", quant.mu)
    if mu <= 0 or mu == 1:
        raise ConfigError("quantizer.mu", quant.mu, "must be > 0 and ≠ 1")
    _integer("quantizer.j_min", quant.j_min)
    if quant.rule not in LEVEL_RULES:
        raise ConfigError("quantizer.rule", quant.rule, f"must be one of {', '.join(LEVEL_RULES)}")
    if quant.rule == "fixed":
        if quant.fixed_m2 is None or _number("quantizer.fixed_m2", quant.fixed_m2) <= 1:
            raise ConfigError("quantizer.fixed_m2", quant.fixed_m2, "must be a number > 1 with rule=fixed")
        if quant.fixed_m2 >= quant.m_phi:
            raise ConfigError("quantizer.fixed_m2", quant.fixed_m2, f"must be below quantizer.m_phi={quant.m_phi}")
    try:
        sector_levels(quant.a_hat, mu, quant.m_phi, int(quant.j_min))
    except ValueError as e:
        raise ConfigError("quantizer.j_min", quant.j_min, str(e)) from None

    if not 0 < _number("controller.gamma", ctrl.gamma) < 1:
        raise ConfigError("controller.gamma", ctrl.gamma, "must lie in (0, 1)")
    if ctrl.Q is not None:
        Q = _matrix("controller.Q", ctrl.Q, (m, m))
        eig = torch.linalg.eigvalsh(0.5 * (Q + Q.T))
        if not bool(((eig > 0) & (eig < 2)).all()) or not torch.allclose(Q, Q.T):
            raise ConfigError("controller.Q", ctrl.Q, "must be symmetric with 0 ≺ Q ≺ 2I")
    if ctrl.R is not None:
        R = _matrix("controller.R", ctrl.R, (n, n))
        if not torch.allclose(R, R.T) or torch.linalg.eigvalsh(R).min() <= 0:
            raise ConfigError("controller.R", ctrl.R, "must be symmetric positive definite")
    if ctrl.K0 is not None:
        _matrix("controller.K0", ctrl.K0, (m, n))
    if _integer("controller.k_on", ctrl.k_on) < 0:
        raise ConfigError("controller.k_on", ctrl.k_on, "must be a non-negative integer")

    if plant.explicit:
        A, B = _matrix("plant.A", plant.A), _matrix("plant.B", plant.B)
        pairs = [("plant.A", A, B)]
        if plant.A_w is not None:
            pairs.append(("plant.A_w", _matrix("plant.A_w", plant.A_w),
                          _matrix("plant.B_w", plant.B_w) if plant.B_w is not None else B))
    else:
        for key in ("plant.b1", "plant.b2"):
            if _number(key, getattr(plant, key.split(".")[1])) == 0:
                raise ConfigError(key, 0.0, "must be non-zero (B needs full column rank)")
        pairs = [("plant.alpha1", *second_order(plant.alpha1, plant.beta1, plant.b1))]
    for key, A, B in pairs:
        if not _stabilizable(A, B):
            raise ConfigError(key, A.tolist(), "(A, B) must be stabilizable")

    trajectories = ev.trajectories
    if trajectories not in (True, False, "auto"):
        raise ConfigError("eval.trajectories", trajectories, "must be true, false or auto")
    if ev.fused not in (True, False, "auto"):
        raise ConfigError("eval.fused", ev.fused, "must be true, false or auto")
    chunk = _integer("eval.chunk", ev.chunk)
    if chunk < 0:
        raise ConfigError("eval.chunk", ev.chunk, "must be an integer ≥ 0 (0: the whole grid at once)")
    shard = ev.shard
    if shard is not None:
        if (not isinstance(shard, list | tuple) or len(shard) != 2 or not all(isinstance(v, int) for v in shard)
                or not 0 <= shard[0] < shard[1]):
            raise ConfigError("eval.shard", shard, "must be [i, n] with integers 0 ≤ i < n (or null)")
        shard = [int(shard[0]), int(shard[1])]
    if trajectories == "auto":
        per_run = (1 if plant.explicit else len(alpha2)) * len(t_d) * len(x0) * sum(
            n_seeds if p > 0 else 1 for p in p_bar)
        runs = evaluated_runs(controllers, max(1, len(seeds)))
        trajectories = experiment in ("fig5", "fig6") or per_run * runs <= AUTO_TRAJECTORIES
    if experiment in ("fig5", "fig6") and not trajectories:
        raise ConfigError("eval.trajectories", ev.trajectories, f"must be true or auto for experiment={experiment} "
                          "(the figure draws the trajectories)")
    if experiment == "fig6" and not any(p > 0 for p in p_bar):
        raise ConfigError("p_bar", p_bar, "must hold a loss level > 0 for experiment=fig6")
    if experiment == "sensitivity":
        validate_spec(cfg.get("sensitivity"), tuple(t_d))
        if any(p > 0 for p in p_bar):
            raise ConfigError("p_bar", p_bar, "must be 0 for experiment=sensitivity (Table 1 is η ≡ 1)")
    if experiment in ("table1", "sensitivity") and plant.explicit:
        raise ConfigError("plant.A", plant.A,
                          f"must be unset for experiment={experiment} (its columns are the α2 axis)")
    train = validate_train(cfg.get("train") or {}, plant)
    algo = validate_algo(cfg["algo"]) if cfg.get("algo") else load_algo("ddpg")
    learners = [c for c in controllers if is_learner(c)]
    if train.p_bar is not None and channel.model == "gilbert_elliott" and channel.burst_len < (
            need := train.p_bar[1] / (1 - train.p_bar[1])):
        raise ConfigError("channel.burst_len", channel.burst_len,
                          f"must be ≥ p̄/(1−p̄) = {need:.3g} for train.p_bar up to {train.p_bar[1]}")
    policy, sb3 = cfg.get("policy"), None
    if sb3_policy:  # an SB3 agent, evaluated as controller "sb3"
        from rl_vs_aqc.sb3 import SB3PolicyError, algorithm, model_path, read_policy

        path = model_path(str(policy))
        if not path.is_file():
            raise ConfigError("policy", policy, f"names no file ({path})")
        try:
            algorithm(path) if sb3_trusted else read_policy(path)  # read as data, unless trusted
        except SB3PolicyError as e:
            raise ConfigError("policy", policy, str(e).split(": ", 1)[-1]) from None
        policy, sb3 = None, str(path)
    if policy is not None and len(learners) > 1:
        raise ConfigError("policy", policy, f"names one policy, but the scenario has {len(learners)} learners "
                          f"({', '.join(learners)})")
    if policy is not None and not (Path(policy) / "actor.pt").is_file() and not (
            Path(policy).name == "actor.pt" and Path(policy).is_file()):
        raise ConfigError("policy", policy, "must be a policy entry (a directory with actor.pt and meta.json) "
                          "or its actor.pt")
    if policy is not None:
        _check_policy_observation(policy, train)
    return RunConfig(
        scenario=str(sc.get("name", "custom")), controllers=controllers, seed=seed,
        train=train, algo=algo, policy=policy, sb3=sb3, policy_cache=str(cfg.get("policy_cache", "outputs/policies")),
        p_bar=tuple(p_bar), alpha2=tuple(alpha2), t_d=tuple(t_d), x0=tuple(x0),
        plant=plant, channel=channel, quantizer=quant, controller=ctrl, seeds=seeds,
        experiment=experiment, certify=certify, sb3_trusted=sb3_trusted,
        eval=EvalConfig(horizon=horizon, n_seeds=n_seeds, tol=float(ev.tol), x_div=float(ev.x_div),
                        tail_fraction=float(ev.tail_fraction), tb_traces=int(ev.tb_traces),
                        trajectories=bool(trajectories), chunk=chunk, shard=shard, fused=ev.fused),
    )


def check_block_keys(block: str, raw: dict, spec: type) -> None:
    """An experiment block (``learners:``, ``sensitivity:``) has only the fields of its dataclass."""
    keys = [f.name for f in dataclasses.fields(spec)]
    unknown = sorted(set(raw) - set(keys))
    if unknown:
        raise ConfigError(f"{block}.{unknown[0]}", raw[unknown[0]], f"is not a key of {block} ({', '.join(keys)})")


def _range(key: str, value: Any, inside: Callable[[float], bool], rule: str) -> list[float] | None:
    """A training distribution's ``[lo, hi]`` (or null), both ends satisfying ``inside``."""
    if value is None:
        return None
    if not isinstance(value, Sequence) or isinstance(value, str) or len(value) != 2:
        raise ConfigError(key, value, "must be a range [lo, hi] (or null)")
    lo, hi = (_number(key, v) for v in value)
    if lo > hi:
        raise ConfigError(key, [lo, hi], "must have lo ≤ hi")
    if not (inside(lo) and inside(hi)):
        raise ConfigError(key, [lo, hi], rule)
    return [lo, hi]


def validate_algo(raw: dict) -> AlgoConfig:
    """The ``algo`` group as its learner's settings: the dataclass its ``_target_`` names (a
    subclass of :class:`AlgoConfig`, defined in the learner's module), the yaml's values checked
    against its fields' types by OmegaConf, then its own :meth:`AlgoConfig.check`."""
    from hydra.utils import get_class
    from omegaconf.errors import OmegaConfBaseException

    raw = dict(raw)
    target = raw.pop("_target_", None)
    if not isinstance(target, str):
        raise ConfigError("algo._target_", target, "must name the learner's settings dataclass (module.Class)")
    try:
        cls = get_class(target)
    except Exception as e:  # noqa: BLE001 - any failure to import it is a wrong _target_
        raise ConfigError("algo._target_", target, f"cannot be imported ({' '.join(str(e).split())[:200]})") from None
    if not (isinstance(cls, type) and issubclass(cls, AlgoConfig)):
        raise ConfigError("algo._target_", target, "must be a subclass of rl_vs_aqc.config.AlgoConfig")
    try:
        merged = OmegaConf.to_container(OmegaConf.merge(OmegaConf.structured(_mutable(cls)), raw),
                                        throw_on_missing=True)
    except OmegaConfBaseException as e:
        key = f"algo.{e.key}" if getattr(e, "key", None) else "algo"
        raise ConfigError(key, raw.get(e.key) if getattr(e, "key", None) else sorted(raw),
                          " ".join(str(e).split("\n")[0].split())) from None
    algo = cls(**merged)
    algo.check()
    return algo


@functools.cache
def load_algo(name: str) -> AlgoConfig:
    """The settings of learner ``name`` from the package's ``conf/algo/<name>.yaml`` (read once)."""
    path = CONF / "algo" / f"{name}.yaml"
    if not path.is_file():
        raise ConfigError("algo", name, f"must be a learner of conf/algo/ ({', '.join(learner_names())})")
    return validate_algo(OmegaConf.to_container(OmegaConf.load(path), resolve=True))


def _check_policy_observation(policy: str, train: TrainConfig) -> None:
    """A loaded policy must see what it was trained on (x, or x with the ack and applied input)."""
    entry = Path(policy) if Path(policy).is_dir() else Path(policy).parent
    try:
        trained = json.loads((entry / "meta.json").read_text())["fingerprint"]["train"].get("observe_ack", False)
    except (OSError, ValueError, KeyError):
        return  # the cache's loader gives the precise message
    if bool(trained) != train.observe_ack:
        raise ConfigError("policy", policy, f"was trained with train.observe_ack={str(trained).lower()}; "
                          "set the same to evaluate it")


def validate_train(raw: dict, plant: PlantConfig | None = None) -> TrainConfig:
    """Check the training group (shared by every learner)."""
    try:
        t = TrainConfig(**raw)
    except TypeError as e:
        raise ConfigError("train", sorted(raw), f"unknown key ({e})") from None
    for key in ("frames", "n_envs", "episode_len", "batch_size", "buffer_size", "eval_every",
                "checkpoint_every", "threads"):
        if _integer(f"train.{key}", getattr(t, key)) < 1:
            raise ConfigError(f"train.{key}", getattr(t, key), "must be an integer ≥ 1")
    if _integer("train.attempts", t.attempts) < 1:
        raise ConfigError("train.attempts", t.attempts, "must be an integer ≥ 1")
    for key in ("learning_starts", "noise_decay_frames", "jobs", "restart_at"):
        if _integer(f"train.{key}", getattr(t, key)) < 0:
            raise ConfigError(f"train.{key}", getattr(t, key), "must be an integer ≥ 0")
    for key in ("lr_actor", "lr_critic", "T_h", "psi", "obs_scale", "updates_per_frame", "u_max", "restart_tail"):
        if _number(f"train.{key}", getattr(t, key)) <= 0:
            raise ConfigError(f"train.{key}", getattr(t, key), "must be > 0")
    for key in ("gamma", "tau"):
        if not 0 < _number(f"train.{key}", getattr(t, key)) < 1:
            raise ConfigError(f"train.{key}", getattr(t, key), "must lie in (0, 1)")
    for key in ("noise_theta", "noise_sigma", "last_init"):
        if _number(f"train.{key}", getattr(t, key)) < 0:
            raise ConfigError(f"train.{key}", getattr(t, key), "must be ≥ 0")
    if not 0 <= _number("train.noise_end", t.noise_end) <= 1:
        raise ConfigError("train.noise_end", t.noise_end, "must lie in [0, 1]")
    if _number("train.x0_high", t.x0_high) < _number("train.x0_low", t.x0_low):
        raise ConfigError("train.x0_high", t.x0_high, f"must be ≥ train.x0_low={t.x0_low}")
    if _integer("train.selection_states", t.selection_states) < 1:
        raise ConfigError("train.selection_states", t.selection_states, "must be ≥ 1")
    if t.preset not in ("quick", "paper", "custom"):
        raise ConfigError("train.preset", t.preset, "must be one of quick, paper, custom")
    alpha2 = _range("train.alpha2", t.alpha2, lambda a: a > 0, "must have α2 > 0 at both ends")
    p_bar = _range("train.p_bar", t.p_bar, lambda p: 0 <= p < 1, "must lie in [0, 1) at both ends")
    if alpha2 is not None and plant is not None and plant.explicit:
        raise ConfigError("train.alpha2", alpha2, "needs the (α, β, b) plant, not explicit matrices plant.A")
    if t.episode_len <= 30 and alpha2 is not None:
        raise ConfigError("train.episode_len", t.episode_len, "must exceed 30 with train.alpha2 (switches at 10…30)")
    return dataclasses.replace(t, alpha2=alpha2, p_bar=p_bar, observe_ack=bool(t.observe_ack))


# ---------------------------------------------------------------- experiment=sensitivity's block
SENSITIVITY_KEYS = ("K0", "x_div", "horizon", "Q", "gamma", "tol")


@dataclass(frozen=True)
class SensitivitySpec:
    """The ``sensitivity`` block of ``conf/experiment/sensitivity.yaml``: the values each key takes."""

    K0: tuple[str, ...] = ("zero", "K_g")
    x_div: tuple[float, ...] = tuple(10.0 ** e for e in range(6, 21)) + (math.inf,)
    horizon: tuple[int, ...] = (300, 750)
    Q: tuple[float, ...] = (0.5, 1.0, 1.9)
    gamma: tuple[float, ...] = (0.25, 0.5, 0.75)
    tol: tuple[float, ...] = (0.1, 0.01)
    j_min: tuple[int, ...] = (-40, -20)
    m_phi: tuple[float, ...] = (5.0, 20.0)


def validate_spec(raw: dict | None, t_d: tuple[int, ...]) -> SensitivitySpec:
    """The block's values as a spec; a bad one raises ConfigError naming ``sensitivity.<key>``."""
    raw = dict(raw or {})
    check_block_keys("sensitivity", raw, SensitivitySpec)
    vals = {k: tuple(v) if isinstance(v, list | tuple) else (v,) for k, v in raw.items()}
    vals = {k: tuple(float(x) if k not in ("K0", "horizon", "j_min") else x for x in v) for k, v in vals.items()}
    spec = SensitivitySpec(**vals)
    checks = (("K0", lambda v: v in ("zero", "K_g"), "each must be zero or K_g"),
              ("x_div", lambda v: v > max(spec.tol), "each must exceed every sensitivity.tol"),
              ("horizon", lambda v: isinstance(v, int) and v > max(t_d),
               f"each must be an integer > max t_d = {max(t_d)}"),
              ("Q", lambda v: 0 < v < 2, "each must lie in (0, 2) (0 ≺ Q ≺ 2I)"),
              ("gamma", lambda v: 0 < v < 1, "each must lie in (0, 1)"),
              ("tol", lambda v: v > 0, "each must be > 0"),
              ("m_phi", lambda v: v > 1, "each must be > 1"))
    for key, ok, rule in checks:
        vs = getattr(spec, key)
        bad = [v for v in vs if not ok(v)]
        if bad or (not vs and key in SENSITIVITY_KEYS):  # j_min and m_phi may be empty: no one-at-a-time rows
            raise ConfigError(f"sensitivity.{key}", list(vs), rule)
    return spec
