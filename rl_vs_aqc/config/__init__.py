"""Validated run configuration: Hydra's composed config → frozen dataclasses.

Each group's settings and checks are in :mod:`rl_vs_aqc.config.groups` (their values in
``conf/<group>/*.yaml`` alone); :func:`validate` reads every group through its schema, checks the
run's own keys (the grid, the seeds, the policy) and the relations between groups. Every check
raises :class:`ConfigError` with one line naming the key, the value and what is allowed; the entry
point prints that line and exits with code 2 before anything is written.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import OmegaConf

from rl_vs_aqc.config.checks import ConfigError, axis, integer, number, schema, structured
from rl_vs_aqc.config.groups import (
    SCHEMAS,
    AlgoConfig,
    ChannelConfig,
    ControllerConfig,
    EvalConfig,
    PlantConfig,
    QuantizerConfig,
    TrainConfig,
)
from rl_vs_aqc.sb3 import PREFIX as SB3_PREFIX

__all__ = ["AlgoConfig", "ChannelConfig", "ConfigError", "ControllerConfig", "EvalConfig", "PlantConfig",
           "QuantizerConfig", "RunConfig", "TrainConfig", "load_algo", "validate", "validate_algo"]

CONF = Path(__file__).resolve().parents[2] / "conf"   # the package's Hydra config tree
MODEL_CONTROLLERS = ("aqc", "ac")      # every other controller is a learner: conf/algo/<name>.yaml
PAPER_EXPERIMENTS = ("fig5", "fig6", "table1", "sensitivity")   # make report
EXPERIMENTS = (*PAPER_EXPERIMENTS, "learners", "tune")  # learners: python report.py experiment=learners;
#                                                           tune: python train.py -m experiment=tune algo=<name>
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


@dataclass(frozen=True)
class RunConfig:
    """One run, validated: the grid α2 × p̄ × t_d × x0 × channel seed, its controllers and every group."""

    scenario: str
    controllers: tuple[str, ...]
    seed: int
    p_bar: tuple[float, ...]
    alpha2: tuple[float, ...]
    t_d: tuple[int, ...]
    x0: tuple[tuple[float, ...], ...]
    plant: PlantConfig
    channel: ChannelConfig
    quantizer: QuantizerConfig
    controller: ControllerConfig
    eval: EvalConfig
    train: TrainConfig
    algo: AlgoConfig                   # the learner of ``algo=`` (conf/algo/)
    policy: str | None                 # a learner's policy entry to evaluate instead of training
    policy_cache: str                  # trained policies, keyed by their training fingerprint
    seeds: tuple[int, ...]             # every learner's training seeds evaluated (empty: the run's seed)
    experiment: str | None             # fig5 | fig6 | table1 | sensitivity | learners: the report artefacts
    certify: bool                      # stability certificates in metrics.json (rl_vs_aqc/run/certify.py)
    sb3: str | None                    # policy=sb3:PATH: a Stable-Baselines3 model, evaluated as controller "sb3"
    sb3_trusted: bool                  # true: load it with SB3's own load, which unpickles it (runs its code)
    device: str                        # where the env path, the networks, the buffer and the update run (resolved)

    def trains(self, controller: str) -> bool:
        """Whether ``controller`` is one of this run's learners (its ``algo=`` or a learner of its
        scenario), not AQC, AC or a policy handed in beside them (``policy=sb3:…``, the API's)."""
        return is_learner(controller) and controller in (*self.controllers, self.algo.name)

    @property
    def learner_frames(self) -> int:
        """How many frames [x(k−i), η(k−1−i), (ηv)(k−1−i)] the learner observes: ``algo.history``, 1
        with ``train.observe_ack`` alone or ``algo.recurrent`` (its LSTM reads one frame a step), 0 when
        it observes x(k) alone (the paper's)."""
        return self.algo.history or int(self.train.observe_ack or self.algo.recurrent > 0)

    @property
    def action_bound(self) -> float:
        """The learner's action bound (:func:`action_bound`)."""
        return action_bound(self.train.u_max, self.algo.residual, self.algo.residual_bound)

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


def register_schemas() -> None:
    """Store each group's dataclass in Hydra's ConfigStore as ``<group>/schema``; every yaml of the
    group lists it first in its defaults, so Hydra rejects unknown keys, wrong types and missing values."""
    cs = ConfigStore.instance()
    for group, node in SCHEMAS.items():
        cs.store(group=group, name="schema", node=schema(node))


register_schemas()


def action_bound(u_max: float, residual: str | None, residual_bound: float) -> float:
    """A learner's action bound: ``train.u_max`` (|u| ≤ 100, the paper's), or |π| ≤
    ``algo.residual_bound`` for a residual learner (``algo.residual``)."""
    return residual_bound if residual else u_max


def run_name(scenario: str, p_bar: Any, seed: Any) -> str:
    """A run's readable directory name: ``<scenario>_p<p̄>_s<seed>`` (p̄ list joined by '-')."""
    items = list(p_bar) if isinstance(p_bar, Sequence) and not isinstance(p_bar, str) else [p_bar]
    return f"{scenario}_p{'-'.join(f'{p:g}' if isinstance(p, (int, float)) else str(p) for p in items)}_s{seed}"


def sqlite_storage(directory: str, name: str) -> str:
    """``sqlite:///<directory>/<name>``, the directory made first (a sweep's Optuna study is created
    before Hydra makes the sweep dir)."""
    path = Path(directory).absolute()
    path.mkdir(parents=True, exist_ok=True)
    return f"sqlite:///{path / name}"


def study_seed(storage: str, study_name: str, base: int) -> int:
    """The sampler seed of a sweep's Optuna study: ``base`` plus the trials the study already holds.

    A sampler seeded alike on every run would repeat its first draws when a stopped sweep is run again
    (the random start-up of TPE), retraining trials the study has; counting them keeps the continued
    sweep reproducible and new."""
    import optuna

    summaries = optuna.get_all_study_summaries(storage)
    return int(base) + sum(s.n_trials for s in summaries if s.study_name == study_name)


for _name, _fn in (("run_name", run_name), ("sqlite_storage", sqlite_storage), ("study_seed", study_seed)):
    if not OmegaConf.has_resolver(_name):
        OmegaConf.register_new_resolver(_name, _fn)


# ---------------------------------------------------------------------- the run
def validate(cfg: dict) -> RunConfig:
    """Check a plain-dict config (``OmegaConf.to_container(cfg, resolve=True)``): every group through
    its schema and its ``check``, the run's own keys, and the relations between them."""
    groups = {name: structured(name, cls, cfg.get(name)) for name, cls in SCHEMAS.items()}
    plant, channel, quant, ctrl, ev, train = groups.values()
    n, m = plant.check()
    quant.check()
    ctrl.check(n, m)
    ev.check()
    train.check(plant)
    algo = validate_algo(cfg.get("algo"))
    if algo.recurrent and algo.seq_len > train.episode_len:
        raise ConfigError("algo.seq_len", algo.seq_len, f"must be ≤ train.episode_len = {train.episode_len} "
                          "(a sequence lies in one plant's row of a collector batch)")
    run = _run_keys(cfg, ev.horizon, n)
    channel.check(("p_bar", max(run["p_bar"])), *([("train.p_bar", train.p_bar[1])] if train.p_bar else []))
    trajectories = _experiment(cfg, run, plant, ev)
    trusted = _flag(cfg, "sb3_trusted")
    policy, sb3 = _policy(cfg, run, train, algo, trusted)
    groups["eval"] = dataclasses.replace(ev, trajectories=trajectories)
    return RunConfig(**run, **groups, algo=algo,
                     policy=policy, sb3=sb3, policy_cache=str(_given(cfg, "policy_cache")),
                     experiment=cfg.get("experiment"), certify=_flag(cfg, "certify"),
                     sb3_trusted=trusted, device=_device(cfg))


def _given(cfg: dict, key: str) -> Any:
    if key not in cfg:
        raise ConfigError(key, None, "must be given (conf/config.yaml sets it)")
    return cfg[key]


def _flag(cfg: dict, key: str) -> bool:
    if not isinstance(flag := _given(cfg, key), bool):
        raise ConfigError(key, flag, "must be true or false")
    return flag


def _device(cfg: dict) -> str:
    """``device``, resolved (``auto``: cuda when torch sees one)."""
    from rl_vs_aqc.devices import resolve

    name = _given(cfg, "device")
    try:
        return resolve(name)
    except ValueError as e:
        raise ConfigError("device", name, str(e)) from None


def _run_keys(cfg: dict, horizon: int, n: int) -> dict:
    """The scenario, the seeds and the grid's axes (p̄, α2, t_d, x0), checked."""
    sc = _given(cfg, "scenario")
    controllers = tuple(sc["controllers"])
    known = {*learner_names(), (cfg.get("algo") or {}).get("name")} - {None}  # conf/algo/ and this run's algo=
    for c in controllers:
        if is_learner(c) and c not in known:
            raise ConfigError("scenario.controllers", c, f"each must be one of {', '.join(MODEL_CONTROLLERS)} or a "
                              f"learner ({', '.join(sorted(known))}, or any algo=<name> of the search path)")
    p_bar = [number("p_bar", p) for p in axis("p_bar", _given(cfg, "p_bar"))]
    for p in p_bar:
        if not 0.0 <= p < 1.0:
            raise ConfigError("p_bar", p, "must lie in [0, 1)")
    t_d = [integer("t_d", t) for t in axis("t_d", _given(cfg, "t_d"))]
    for t in t_d:
        if not 0 <= t < horizon:
            raise ConfigError("t_d", t, f"must be a step index in [0, eval.horizon={horizon})")
    x0 = axis("x0", _given(cfg, "x0"))
    if not isinstance(x0[0], Sequence):
        x0 = [x0]  # a single vector
    for v in x0:
        if not isinstance(v, Sequence) or len(v) != n:
            raise ConfigError("x0", v, f"each initial state must be a list of {n} numbers")
    return dict(scenario=str(sc["name"]), controllers=controllers, seed=integer("seed", _given(cfg, "seed")),
                seeds=_seeds(cfg), p_bar=tuple(p_bar), t_d=tuple(t_d),
                alpha2=tuple(number("alpha2", a) for a in axis("alpha2", _given(cfg, "alpha2"))),
                x0=tuple(tuple(number("x0", c) for c in v) for v in x0))


def _seeds(cfg: dict) -> tuple[int, ...]:
    """``seeds`` (or its old name ``ddpg_seeds``, read with a one-line notice): distinct integers."""
    seeds = _given(cfg, "seeds")
    if cfg.get("ddpg_seeds") is not None:
        if seeds is not None:
            raise ConfigError("ddpg_seeds", cfg["ddpg_seeds"], "is the old name of seeds: give seeds alone")
        seeds = cfg["ddpg_seeds"]
        print(f"notice: ddpg_seeds is now seeds (every learner's training seeds): read as seeds={seeds}",
              file=sys.stderr)
    seeds = () if seeds is None else tuple(integer("seeds", s) for s in axis("seeds", seeds))
    if len(set(seeds)) != len(seeds):
        raise ConfigError("seeds", list(seeds), "must not repeat a seed")
    return seeds


def _experiment(cfg: dict, run: dict, plant: PlantConfig, ev: EvalConfig) -> bool:
    """The experiment's relations to the grid; returns whether trajectories are kept (``auto`` resolved)."""
    experiment, p_bar = cfg.get("experiment"), run["p_bar"]
    if experiment is not None and experiment not in EXPERIMENTS:
        raise ConfigError("experiment", experiment, f"must be one of {', '.join(EXPERIMENTS)} (or null)")
    trajectories = ev.trajectories
    if trajectories == "auto":
        per_run = (1 if plant.explicit else len(run["alpha2"])) * len(run["t_d"]) * len(run["x0"]) * sum(
            ev.n_seeds if p > 0 else 1 for p in p_bar)
        runs = evaluated_runs(run["controllers"], max(1, len(run["seeds"])))
        trajectories = experiment in ("fig5", "fig6") or per_run * runs <= AUTO_TRAJECTORIES
    if experiment in ("fig5", "fig6") and not trajectories:
        raise ConfigError("eval.trajectories", ev.trajectories, f"must be true or auto for experiment={experiment} "
                          "(the figure draws the trajectories)")
    if experiment == "fig6" and not any(p > 0 for p in p_bar):
        raise ConfigError("p_bar", list(p_bar), "must hold a loss level > 0 for experiment=fig6")
    if experiment == "sensitivity":
        validate_spec(cfg.get("sensitivity"), run["t_d"])
        if any(p > 0 for p in p_bar):
            raise ConfigError("p_bar", list(p_bar), "must be 0 for experiment=sensitivity (Table 1 is η ≡ 1)")
    if experiment in ("table1", "sensitivity") and plant.explicit:
        raise ConfigError("plant.A", plant.A,
                          f"must be unset for experiment={experiment} (its columns are the α2 axis)")
    return bool(trajectories)


def _policy(cfg: dict, run: dict, train: TrainConfig, algo: AlgoConfig, trusted: bool
            ) -> tuple[str | None, str | None]:
    """``policy=``: a learner's cache entry (or its actor.pt), or ``sb3:PATH`` (then returned as the
    second item, read as data unless ``sb3_trusted``)."""
    policy, sb3 = _given(cfg, "policy"), None
    learners = [c for c in run["controllers"] if is_learner(c)]
    if policy is not None and str(policy).startswith(SB3_PREFIX):  # an SB3 agent, evaluated as controller "sb3"
        from rl_vs_aqc.sb3 import SB3PolicyError, algorithm, model_path, read_policy

        path = model_path(str(policy))
        if not path.is_file():
            raise ConfigError("policy", policy, f"names no file ({path})")
        try:
            algorithm(path) if trusted else read_policy(path)  # read as data, unless trusted
        except SB3PolicyError as e:
            raise ConfigError("policy", policy, str(e).split(": ", 1)[-1]) from None
        return None, str(path)
    if policy is None:
        return None, sb3
    if len(run["seeds"]) > 1:
        raise ConfigError("seeds", list(run["seeds"]), "must hold at most one seed when policy= names "
                          "the policy (set seeds=null)")
    if len(learners) > 1:
        raise ConfigError("policy", policy, f"names one policy, but the scenario has {len(learners)} learners "
                          f"({', '.join(learners)})")
    if not (Path(policy) / "actor.pt").is_file() and not (Path(policy).name == "actor.pt" and Path(policy).is_file()):
        raise ConfigError("policy", policy, "must be a policy entry (a directory with actor.pt and meta.json) "
                          "or its actor.pt")
    _check_policy_observation(policy, train, algo)
    return policy, None


def check_block_keys(block: str, raw: dict, spec: type) -> None:
    """An experiment block (``learners:``, ``sensitivity:``) has exactly the fields of its dataclass."""
    keys = [f.name for f in dataclasses.fields(spec)]
    unknown, missing = sorted(set(raw) - set(keys)), [k for k in keys if k not in raw]
    if unknown:
        raise ConfigError(f"{block}.{unknown[0]}", raw[unknown[0]], f"is not a key of {block} ({', '.join(keys)})")
    if missing:
        home = block.split(".")[0]
        raise ConfigError(f"{block}.{missing[0]}", None, f"must be given (conf/experiment/{home}.yaml sets it)")


# ---------------------------------------------------------------------- the learner
def validate_algo(raw: dict | None) -> AlgoConfig:
    """The ``algo`` group as its learner's settings: the dataclass its ``_target_`` names (a
    subclass of :class:`AlgoConfig`, defined in the learner's module), the yaml's values checked
    against its fields' types by OmegaConf, then its own :meth:`AlgoConfig.check`."""
    from hydra.utils import get_class

    if not isinstance(raw, dict):
        raise ConfigError("algo", raw, "must be a learner's settings (algo=<name>, conf/algo/)")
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
    algo = structured("algo", cls, raw)
    algo.check()
    return algo


@functools.cache
def load_algo(name: str) -> AlgoConfig:
    """The settings of learner ``name`` from the package's ``conf/algo/<name>.yaml`` (read once)."""
    path = CONF / "algo" / f"{name}.yaml"
    if not path.is_file():
        raise ConfigError("algo", name, f"must be a learner of conf/algo/ ({', '.join(learner_names())})")
    raw = OmegaConf.to_container(OmegaConf.load(path), resolve=True)
    if "defaults" in raw:  # a tuned recipe (experiment=tune): its training values come with it
        raise ConfigError("algo", name, f"sets training values too (a tuned recipe): select it with algo={name} "
                          "(or learners.algos), not beside another learner")
    return validate_algo(raw)


def _check_policy_observation(policy: str, train: TrainConfig, algo: AlgoConfig) -> None:
    """A loaded policy must see what it was trained on (x, or x with the ack and applied input, or
    its last ``algo.history`` of them)."""
    entry = Path(policy) if Path(policy).is_dir() else Path(policy).parent
    try:
        fp = json.loads((entry / "meta.json").read_text())["fingerprint"]
        trained, history = fp["train"].get("observe_ack", False), fp["algo"].get("history", 0)
        residual = fp["algo"].get("residual"), fp["algo"].get("residual_bound")
        recurrent = fp["algo"].get("recurrent", 0)
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return  # the cache's loader gives the precise message
    if bool(trained) != train.observe_ack:
        raise ConfigError("policy", policy, f"was trained with train.observe_ack={str(trained).lower()}; "
                          "set the same to evaluate it")
    if history != algo.history:
        raise ConfigError("policy", policy, f"was trained with algo.history={history}; set the same to evaluate it")
    if recurrent != algo.recurrent:
        raise ConfigError("policy", policy, f"was trained with algo.recurrent={recurrent}; set the same to evaluate it")
    if residual[0] != algo.residual or (algo.residual and residual[1] != algo.residual_bound):
        given = f"algo.residual={residual[0]}" + (f", algo.residual_bound={residual[1]}" if residual[0] else "")
        raise ConfigError("policy", policy, f"was trained with {given}; set the same to evaluate it")


# ---------------------------------------------------------------- experiment=sensitivity's block
SENSITIVITY_KEYS = ("K0", "x_div", "horizon", "Q", "gamma", "tol")


@dataclass(frozen=True)
class SensitivitySpec:
    """The ``sensitivity`` block of ``conf/experiment/sensitivity.yaml``: the values each key takes."""

    K0: tuple[str, ...]       # each: zero or K_g
    x_div: tuple[float, ...]
    horizon: tuple[int, ...]
    Q: tuple[float, ...]
    gamma: tuple[float, ...]
    tol: tuple[float, ...]
    j_min: tuple[int, ...]    # one at a time, the others at the run's values (may be empty)
    m_phi: tuple[float, ...]  # likewise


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
