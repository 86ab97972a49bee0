"""Each config group's settings, as it reaches the code: a frozen dataclass whose fields and types
are the group's schema (Hydra checks the yaml against it, :func:`~rl_vs_aqc.config.checks.structured`
again after resolution) and whose ``check`` tests what types cannot say (ranges, relations).

The values live in the group's yaml alone (``conf/<group>/*.yaml``): the dataclasses have no defaults.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import ClassVar

import torch

from rl_vs_aqc.config.checks import ConfigError, at_least, interval, matrix, number, stabilizable
from rl_vs_aqc.plant import second_order
from rl_vs_aqc.quantizer import sector_levels

CHANNEL_MODELS = ("bernoulli", "gilbert_elliott")
LEVEL_RULES = ("auto", "trajectory", "fixed")
TRAIN_PRESETS = ("quick", "paper", "custom")


@dataclass(frozen=True)
class PlantConfig:
    """Nominal (α1, β1, b1) and perturbed (α2 from the grid, β2, b2) instances of
    (eq:simulation_system), or explicit matrices A, B, A_w, B_w (then the α2 axis is unused)."""

    alpha1: float
    beta1: float
    b1: float
    beta2: float
    b2: float
    A: list | None
    B: list | None
    A_w: list | None
    B_w: list | None

    @property
    def explicit(self) -> bool:
        return self.A is not None

    def without_switch(self) -> PlantConfig:
        """The perturbed plant made the nominal one (explicit: no A_w, B_w; else β2 = β1, b2 = b1,
        and the grid's α2 must be α1)."""
        return (dataclasses.replace(self, A_w=None, B_w=None) if self.explicit
                else dataclasses.replace(self, beta2=self.beta1, b2=self.b1))

    def check(self) -> tuple[int, int]:
        """The state and input dimensions (n, m); shapes, B's rank and (A, B) stabilizable checked."""
        if not self.explicit:
            for key in ("b1", "b2"):
                if number(f"plant.{key}", getattr(self, key)) == 0:
                    raise ConfigError(f"plant.{key}", 0.0, "must be non-zero (B needs full column rank)")
            A, B = second_order(self.alpha1, self.beta1, self.b1)
            if not stabilizable(A, B):
                raise ConfigError("plant.alpha1", A.tolist(), "(A, B) must be stabilizable")
            return 2, 1
        A = matrix("plant.A", self.A)
        n = A.shape[0]
        if A.shape != (n, n):
            raise ConfigError("plant.A", self.A, "must be square")
        if self.B is None:
            raise ConfigError("plant.B", None, f"must be given (an {n}×m matrix) with plant.A")
        B = matrix("plant.B", self.B)
        m = B.shape[1]
        matrix("plant.B", self.B, (n, m))
        if torch.linalg.matrix_rank(B) < m:
            raise ConfigError("plant.B", self.B, "must have full column rank")
        pairs = [("plant.A", A, B)]
        if self.A_w is not None:
            pairs.append(("plant.A_w", matrix("plant.A_w", self.A_w, (n, n)),
                          B if self.B_w is None else matrix("plant.B_w", self.B_w, (n, m))))
        elif self.B_w is not None:
            matrix("plant.B_w", self.B_w, (n, m))
        for key, A_, B_ in pairs:
            if not stabilizable(A_, B_):
                raise ConfigError(key, A_.tolist(), "(A, B) must be stabilizable")
        return n, m


@dataclass(frozen=True)
class ChannelConfig:
    model: str
    burst_len: float

    def check(self, *limits: tuple[str, float]) -> None:
        """``limits``: (key, the largest p̄ it asks for); Gilbert–Elliott needs burst_len ≥ p̄/(1−p̄)."""
        if self.model not in CHANNEL_MODELS:
            raise ConfigError("channel.model", self.model, f"must be one of {', '.join(CHANNEL_MODELS)}")
        if number("channel.burst_len", self.burst_len) < 1:
            raise ConfigError("channel.burst_len", self.burst_len, "must be ≥ 1 (steps)")
        for key, p in limits:
            if self.model == "gilbert_elliott" and self.burst_len < (need := p / (1 - p)):
                raise ConfigError("channel.burst_len", self.burst_len,
                                  f"must be ≥ p̄/(1−p̄) = {need:.3g} for {key} up to {p}")


@dataclass(frozen=True)
class QuantizerConfig:
    a_hat: float
    mu: float
    m_phi: float
    j_min: int
    rule: str
    fixed_m2: float | None
    enabled: bool      # false: no quantizer in the evaluation, v = u (AQC's law is then AC's)

    def check(self) -> None:
        if number("quantizer.m_phi", self.m_phi) <= 1:
            raise ConfigError("quantizer.m_phi", self.m_phi, "must be > 1")
        at_least("quantizer", self, ("a_hat",), 0, strict=True)
        if number("quantizer.mu", self.mu) <= 0 or self.mu == 1:
            raise ConfigError("quantizer.mu", self.mu, "must be > 0 and ≠ 1")
        if self.rule not in LEVEL_RULES:
            raise ConfigError("quantizer.rule", self.rule, f"must be one of {', '.join(LEVEL_RULES)}")
        if self.rule == "fixed":
            if self.fixed_m2 is None or number("quantizer.fixed_m2", self.fixed_m2) <= 1:
                raise ConfigError("quantizer.fixed_m2", self.fixed_m2, "must be a number > 1 with rule=fixed")
            if self.fixed_m2 >= self.m_phi:
                raise ConfigError("quantizer.fixed_m2", self.fixed_m2, f"must be below quantizer.m_phi={self.m_phi}")
        try:
            sector_levels(self.a_hat, self.mu, self.m_phi, self.j_min)
        except ValueError as e:
            raise ConfigError("quantizer.j_min", self.j_min, str(e)) from None


@dataclass(frozen=True)
class ControllerConfig:
    """The AQC/AC design (Theorem 1): γ, Q (m×m), R (n×n; identity if null), K0 (m×n; zeros)."""

    gamma: float
    Q: list | None
    R: list | None
    K0: list | None
    k_on: int

    def check(self, n: int, m: int) -> None:
        if not 0 < number("controller.gamma", self.gamma) < 1:
            raise ConfigError("controller.gamma", self.gamma, "must lie in (0, 1)")
        if self.Q is not None:
            Q = matrix("controller.Q", self.Q, (m, m))
            eig = torch.linalg.eigvalsh(0.5 * (Q + Q.T))
            if not bool(((eig > 0) & (eig < 2)).all()) or not torch.allclose(Q, Q.T):
                raise ConfigError("controller.Q", self.Q, "must be symmetric with 0 ≺ Q ≺ 2I")
        if self.R is not None:
            R = matrix("controller.R", self.R, (n, n))
            if not torch.allclose(R, R.T) or torch.linalg.eigvalsh(R).min() <= 0:
                raise ConfigError("controller.R", self.R, "must be symmetric positive definite")
        if self.K0 is not None:
            matrix("controller.K0", self.K0, (m, n))
        if self.k_on < 0:
            raise ConfigError("controller.k_on", self.k_on, "must be a non-negative integer")


@dataclass(frozen=True)
class EvalConfig:
    horizon: int
    n_seeds: int
    tol: float
    x_div: float
    tail_fraction: float
    tb_traces: int
    trajectories: bool | str   # save trajectories.pt (every rollout); false: only what the metrics need;
    #                            auto: true up to AUTO_TRAJECTORIES rollouts (resolved by validate)
    chunk: int                 # plants rolled out at once (0: all, a learner's seeds together); memory is bounded by it
    shard: list[int] | None    # [i, n]: only the i-th of n disjoint, balanced parts of the grid
    fused: bool | str          # AQC/AC through the fused C++ step (same records); auto: from AUTO_FUSED
    #                            rollouts a controller, when trajectories are not kept

    def check(self) -> None:
        at_least("eval", self, ("horizon", "n_seeds"), 1, whole=True)
        at_least("eval", self, ("tb_traces",), 0, whole=True)
        at_least("eval", self, ("chunk",), 0, whole=True, note=" (0: the whole grid at once)")
        at_least("eval", self, ("tol",), 0, strict=True)
        if number("eval.x_div", self.x_div) <= self.tol:
            raise ConfigError("eval.x_div", self.x_div, "must exceed eval.tol")
        if not 0 < number("eval.tail_fraction", self.tail_fraction) <= 1:
            raise ConfigError("eval.tail_fraction", self.tail_fraction, "must lie in (0, 1]")
        for key in ("trajectories", "fused"):
            if getattr(self, key) not in (True, False, "auto"):
                raise ConfigError(f"eval.{key}", getattr(self, key), "must be true, false or auto")
        shard = self.shard
        if shard is not None and (len(shard) != 2 or not all(type(v) is int for v in shard)
                                  or not 0 <= shard[0] < shard[1]):
            raise ConfigError("eval.shard", self.shard, "must be [i, n] with integers 0 ≤ i < n (or null)")


@dataclass(frozen=True)
class TrainConfig:
    """Training (SPEC §4), every learner's: ``conf/train/quick.yaml`` holds each value and its reason,
    ``paper.yaml`` the paper preset's differences. The paper fixes the networks, the learning rates
    and the discount; the rest are this project's measured choices."""

    preset: str
    frames: int                    # environment steps in all
    n_envs: int                    # training plants stepped together
    episode_len: int               # T: steps before truncation
    batch_size: int
    buffer_size: int
    updates_per_frame: float
    learning_starts: int           # frames collected before the first update
    lr_actor: float
    lr_critic: float
    gamma: float
    tau: float
    noise_theta: float
    noise_sigma: float
    noise_decay_frames: int        # 0: constant noise; else linear decay of the scale to noise_end
    noise_end: float
    u_max: float                   # action bound |u_r| ≤ 𝒜_φ = 100 (paper)
    obs_scale: float
    last_init: float
    T_h: float
    psi: float
    x0_low: float
    x0_high: float
    mirror: bool                   # also store each transition reflected through the origin
    eval_every: int                # frames between noise-free evaluations (the best is kept)
    checkpoint_every: int
    resume: bool
    threads: int
    compile: bool                  # the update under torch.compile (the same update up to rounding: own cache key)
    jobs: int                      # processes that train missing seeds at once (0: one per usable core)
    ensemble: bool                 # train missing seeds together in one process (stacked, one update)
    alpha2: list[float] | None     # [lo, hi]: each episode switches to α2 ~ U[lo, hi] at t_d ~ U{10..30}
    p_bar: list[float] | None      # [lo, hi]: packet loss in training, p̄ ~ U[lo, hi] per episode
    observe_ack: bool              # the learner also observes the last ack η(k−1) and applied input
    restart_at: int                # frames after which a hopeless attempt restarts (0: never)
    restart_tail: float            # hopeless: three evaluations in a row left an x0's tail above this
    attempts: int                  # attempts at most (fresh networks and seed each), within train.frames
    eval_target: bool              # also evaluate (and maybe keep) the target actor, the Polyak average
    selection_states: int          # keep-best and restart rule judge a policy from this many held-out x0 ...
    selection_seed: int            # ... a Latin hypercube of the training box drawn with this seed, not the test x0

    def check(self, plant: PlantConfig) -> None:
        at_least("train", self, ("frames", "n_envs", "episode_len", "batch_size", "buffer_size", "eval_every",
                                 "checkpoint_every", "threads", "attempts", "selection_states"), 1, whole=True)
        at_least("train", self, ("learning_starts", "noise_decay_frames", "jobs", "restart_at"), 0, whole=True)
        at_least("train", self, ("lr_actor", "lr_critic", "T_h", "psi", "obs_scale", "updates_per_frame",
                                 "u_max", "restart_tail"), 0, strict=True)
        at_least("train", self, ("noise_theta", "noise_sigma", "last_init"), 0)
        for key, lo, hi in (("gamma", 0, 1), ("tau", 0, 1)):
            if not lo < number(f"train.{key}", getattr(self, key)) < hi:
                raise ConfigError(f"train.{key}", getattr(self, key), "must lie in (0, 1)")
        if not 0 <= number("train.noise_end", self.noise_end) <= 1:
            raise ConfigError("train.noise_end", self.noise_end, "must lie in [0, 1]")
        if number("train.x0_high", self.x0_high) < number("train.x0_low", self.x0_low):
            raise ConfigError("train.x0_high", self.x0_high, f"must be ≥ train.x0_low={self.x0_low}")
        if self.preset not in TRAIN_PRESETS:
            raise ConfigError("train.preset", self.preset, f"must be one of {', '.join(TRAIN_PRESETS)}")
        interval("train.alpha2", self.alpha2, lambda a: a > 0, "must have α2 > 0 at both ends")
        interval("train.p_bar", self.p_bar, lambda p: 0 <= p < 1, "must lie in [0, 1) at both ends")
        if self.alpha2 is not None and plant.explicit:
            raise ConfigError("train.alpha2", self.alpha2, "needs the (α, β, b) plant, not explicit matrices plant.A")
        if self.episode_len <= 30 and self.alpha2 is not None:
            raise ConfigError("train.episode_len", self.episode_len,
                              "must exceed 30 with train.alpha2 (switches at 10…30)")


RESIDUAL_PRIORS = (None, "aqc")  # algo.residual: the prior a residual learner corrects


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
    history: int                      # k: observe the last k frames [x, η, ηv] (0: x(k) alone, the paper's)
    hidden: int                       # the actor's hidden width h (25, the paper's); the critic's 2h and h
    residual: str | None              # "aqc": u = u_AQC + π, the learner a bounded correction (null: u = π)
    residual_bound: float             # |π| ≤ this with algo.residual (the learner's action bound then)
    recurrent: int                    # H > 0: an LSTM memory of H units over the frames [x, η, ηv] (0: none)
    search: dict[str, str]            # experiment=tune: the learner's own keys and their Optuna ranges

    RECURRENT: ClassVar[str | None] = None  # the module of the learner's recurrent form (algo.recurrent > 0)

    def check(self) -> None:
        """What the fields' types cannot say (ranges, relations): ``ConfigError`` naming the key."""
        if self.updates_per_frame is not None and number("algo.updates_per_frame", self.updates_per_frame) <= 0:
            raise ConfigError("algo.updates_per_frame", self.updates_per_frame, "must be > 0 (or null)")
        at_least("algo", self, ("quick_frames", "quick_restart_at", "history"), 0, whole=True)
        at_least("algo", self, ("hidden",), 1, whole=True)
        if self.residual not in RESIDUAL_PRIORS:
            raise ConfigError("algo.residual", self.residual, "must be null or one of "
                              + ", ".join(p for p in RESIDUAL_PRIORS if p))
        at_least("algo", self, ("residual_bound",), 0, strict=True)
        self.check_recurrent()

    def check_recurrent(self) -> None:
        """``algo.recurrent`` = H ≥ 0 units, for a learner with a recurrent form; the memory is the
        LSTM's alone (no ``algo.history``, no residual)."""
        at_least("algo", self, ("recurrent",), 0, whole=True)
        if not self.recurrent:
            return
        if self.RECURRENT is None:
            raise ConfigError("algo.recurrent", self.recurrent,
                              f"must be 0: {self.name} has no recurrent form (sac has)")
        if self.history:
            raise ConfigError("algo.history", self.history, "must be 0 with algo.recurrent (its LSTM is the memory)")
        if self.residual:
            raise ConfigError("algo.residual", self.residual, "must be null with algo.recurrent")


SCHEMAS = {"plant": PlantConfig, "channel": ChannelConfig, "quantizer": QuantizerConfig,
           "controller": ControllerConfig, "eval": EvalConfig, "train": TrainConfig}
