"""``experiment=learners``: every learner (``learners.algos``) trained on every training
distribution (``learners.distributions``) for each training seed, evaluated on the Table-1 grid
with loss and on the nominal plant, AQC and AC beside them; one row per (algorithm × distribution)
in ``learners.csv``/``.md``, the robustness maps in ``learners.png``. Each of ``learners.variants``
adds a row family (its own algorithms × distributions, trained with its overrides, such as
``algo.history=4``: a learner with memory).

A row's statistics, over its training seeds:
- ``nominal_ok``: seeds meeting the nominal verdict (α2 = α1, η ≡ 1, stable from every test x0);
- the Table-1 α2 edge per seed (the largest α2 up to which every α2 of the grid is ✓ at
  ``learners.edge_p_bar``; 0 when α2 = 1 already fails): median, range, and the interquartile mean
  with a 95 % stratified-bootstrap interval (``rliable``);
- P(✓) at α2 = ``learners.at_alpha2`` for every p̄ > 0: successes over trials (training seed ×
  channel seed, ✓ = stable for every t_d and x0), with a 95 % Wilson interval;
- IAE and peak ‖x‖ relative to AQC's: on every rollout of the grid (α2, p̄, t_d, x0, channel seed)
  where the row's policy and AQC are both stable, the ratio of the row's to AQC's; the median
  ratio over those rollouts with a 95 % percentile-bootstrap interval that resamples training seeds
  (the rollouts of one seed are not independent; a row of one seed resamples its rollouts);
- the training wall per seed (the cache entry's ``train_seconds``, an ensemble's over its size): IQM
  with its interval, maximum.
"""

from __future__ import annotations

import dataclasses
import json
import math
import statistics
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from hydra.errors import MissingConfigException

from rl_vs_aqc.config import ConfigError, RunConfig, check_block_keys, is_learner, learner_names, validate
from rl_vs_aqc.file_formats import atomic_write, read_records, write_json, write_text
from rl_vs_aqc.report import stats

DISTRIBUTIONS = ("nominal", "alpha2", "alpha2_loss", "alpha2_loss_ack")
USER_ROW_KEYS = ("algo", "scenario.controllers", "experiment")  # set per row: refused among the user's overrides
ROW_KEYS = (*USER_ROW_KEYS, "scenario.name")                      # and in a variant's overrides
BASELINES = ("aqc", "ac")
BOOTSTRAP_REPS = 2000


@dataclass(frozen=True)
class Variant:
    """A row family of ``learners.variants``: ``algos`` × ``distributions``, each trained and
    evaluated with ``overrides`` (``algo.history=4``) on top of its row's own."""

    algos: tuple[str, ...]
    distributions: tuple[str, ...]
    overrides: tuple[str, ...]


@dataclass(frozen=True)
class LearnersSpec:
    """The ``learners`` block of ``conf/experiment/learners.yaml``."""

    algos: tuple[str, ...]             # any learners of the algo group (conf/algo/ or a search path)
    distributions: tuple[str, ...]     # of DISTRIBUTIONS
    alpha2: tuple[float, float]        # the randomized distributions' α2 range
    p_bar: tuple[float, float]         # and their p̄ range
    edge_p_bar: float                  # the Table-1 α2 edge is read at this p̄
    at_alpha2: float                   # P(✓) is read at this α2 for every p̄ > 0 of the grid
    variants: dict[str, Variant]       # label → a row family beyond algos × distributions

    def row_keys(self) -> list[tuple[str, str, str]]:
        """(algorithm, distribution, variant label) of every row, the memoryless ones first ("")."""
        keys = [(a, d, "") for a in self.algos for d in self.distributions]
        return keys + [(a, d, v) for v, f in self.variants.items() for a in f.algos for d in f.distributions]

    def variant_panels(self) -> dict[str, str]:
        """The figure's panels after the algorithms × distributions grid, each variant's row: its name
        (:func:`panel`) → its title, the tables' learner over its distribution."""
        return {panel(a, d, v): f"{row_label(a, v)}\n{d}" for a, d, v in self.row_keys() if v}


def row_name(algo: str, distribution: str, variant: str = "") -> str:
    """A row's run directory and scenario suffix: ``<algo>_<distribution>[_<variant>]``."""
    return f"{algo}_{distribution}" + (f"_{variant}" if variant else "")


def panel(algo: str, distribution: str, variant: str = "") -> str:
    """A row's key in the figure's panels, the answer and the tables' data: ``<algo>[+<variant>]/<distribution>``
    (its printed name is :func:`row_label`'s)."""
    return f"{algo}{'+' + variant if variant else ''}/{distribution}"


def training_cost(cfg: RunConfig) -> float:
    """A training's updates, the order the pool takes them in (the costliest first, so it ends together)."""
    return cfg.train.frames * (cfg.algo.updates_per_frame or cfg.train.updates_per_frame)


def _override_key(override: str) -> str:
    """The key of a Hydra override ``[+|~]key=value``."""
    return override.split("=")[0].lstrip("+~")


def _check_names(key: str, vals: tuple, allowed: tuple[str, ...] | None) -> None:
    """``vals`` distinct names of ``allowed`` (``None``: any learner), at least one."""
    bad = [v for v in vals if not (is_learner(v) if allowed is None else v in allowed)]
    if bad or not vals or len(set(vals)) != len(vals):
        names = ", ".join(allowed or (*learner_names(), "or any algo=<name> of the search path"))
        raise ConfigError(key, list(vals), f"must be distinct names from {names}")


def _variant(label: str, raw) -> Variant:
    key = f"learners.variants.{label}"
    if not label.isidentifier() or not isinstance(raw, dict):
        raise ConfigError(key, raw, "must be a label (letters, digits, _) naming {algos, distributions, overrides}")
    check_block_keys(key, raw, Variant)
    v = Variant(**{k: tuple(x) if isinstance(x, list | tuple) else (x,) for k, x in raw.items()})
    _check_names(f"{key}.algos", v.algos, None)
    _check_names(f"{key}.distributions", v.distributions, DISTRIBUTIONS)
    bad = [o for o in v.overrides if not isinstance(o, str) or "=" not in o or _override_key(o) in ROW_KEYS]
    if bad or not v.overrides:
        raise ConfigError(f"{key}.overrides", list(v.overrides), "must be key=value overrides, at least one, none of "
                          f"{', '.join(ROW_KEYS)} (set per row)")
    return v


def validate_spec(raw: dict | None) -> LearnersSpec:
    raw = dict(raw or {})
    check_block_keys("learners", raw, LearnersSpec)
    variants = raw.pop("variants") or {}
    if not isinstance(variants, dict):
        raise ConfigError("learners.variants", variants, "must map labels to {algos, distributions, overrides}")
    spec = LearnersSpec(**{k: tuple(v) if isinstance(v, list) else v for k, v in raw.items()},
                        variants={label: _variant(label, v) for label, v in variants.items()})
    _check_names("learners.algos", spec.algos, None)  # any learner
    _check_names("learners.distributions", spec.distributions, DISTRIBUTIONS)
    return spec


def distribution_overrides(name: str, spec: LearnersSpec) -> list[str]:
    """The ``train.*`` overrides of training distribution ``name``."""
    a = f"train.alpha2=[{spec.alpha2[0]},{spec.alpha2[1]}]"
    p = f"train.p_bar=[{spec.p_bar[0]},{spec.p_bar[1]}]"
    return {"nominal": [], "alpha2": [a], "alpha2_loss": [a, p],
            "alpha2_loss_ack": [a, p, "train.observe_ack=true"]}[name]




@dataclass(frozen=True)
class Row:
    """One (algorithm × distribution [× variant]) of the experiment: its run's name, config and
    resolved dict."""

    algo: str
    distribution: str
    cfg: RunConfig
    raw: dict
    variant: str = ""

    @property
    def name(self) -> str:
        return row_name(self.algo, self.distribution, self.variant)


def compose_rows(compose: Callable[[list[str]], dict], overrides: list[str]
                 ) -> tuple[LearnersSpec, RunConfig, dict, list[Row]]:
    """The experiment's spec, its baseline run (AQC, AC) and one run per algorithm × distribution,
    each composed by Hydra from ``experiment=learners``, the user's ``overrides`` and its own
    ``algo=``, controller and ``train.*`` overrides, and validated."""
    for o in overrides:
        if _override_key(o) in USER_ROW_KEYS:
            raise ConfigError(o.split("=")[0], o.split("=", 1)[-1], "is set per row by experiment=learners "
                              "(choose the learners with learners.algos)")
    base_raw = compose(["experiment=learners", *overrides])
    spec = validate_spec(base_raw.get("learners"))
    base = validate(base_raw)
    rows = []
    for algo, dist, variant in spec.row_keys():
        name = row_name(algo, dist, variant)
        extra = list(spec.variants[variant].overrides) if variant else []
        try:
            raw = compose(["experiment=learners", *overrides, f"algo={algo}", f"scenario.controllers=[{algo}]",
                           f"scenario.name=learners_{name}", *distribution_overrides(dist, spec), *extra])
        except MissingConfigException:
            key = f"learners.variants.{variant}.algos" if variant else "learners.algos"
            raise ConfigError(key, algo, f"is not a learner of the algo group "
                              f"({', '.join(learner_names())}, or a search path's)") from None
        rows.append(Row(algo, dist, validate(raw), raw, variant))
    return spec, base, base_raw, rows


# ------------------------------------------------------------------ statistics
def iqm_interval(values: list[float], seed: int = 0) -> tuple[float, float, float]:
    """Interquartile mean of ``values`` and its 95 % stratified-bootstrap interval (rliable)."""
    from rliable import library as rly

    x = np.asarray(values, dtype=float).reshape(-1, 1)
    # rliable's StratifiedBootstrap draws its resamples from numpy's global RNG (update_indices calls
    # np.random.choice; random_state goes only to arch's own generator): seed it, and put it back
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        with warnings.catch_warnings():  # arch deprecates the RandomState that rliable hands it
            warnings.simplefilter("ignore", FutureWarning)
            point, ci = rly.get_interval_estimates({"x": x}, lambda s: np.array([stats.iqm(s)]),
                                                   reps=BOOTSTRAP_REPS, random_state=np.random.RandomState(seed))
    finally:
        np.random.set_state(state)
    return float(point["x"][0]), float(ci["x"][0, 0]), float(ci["x"][1, 0])


def seed_edges(records: list[dict], p_bar: float) -> dict:
    """Per training seed the Table-1 α2 edge at ``p_bar`` (0 when the smallest α2 is ✗)."""
    checks: dict = {}
    for t, ok in stats.trials([r for r in records if r["p_bar"] == p_bar]).items():
        checks.setdefault(t[3], {})[t[1]] = ok
    return {s: stats.edge(c) or 0.0 for s, c in checks.items()}


def nominal_ok(records: list[dict]) -> dict:
    """Per training seed: stable from every x0 (and t_d) of the nominal run."""
    ok: dict = {}
    for r in records:
        ok[r.get("train_seed")] = ok.get(r.get("train_seed"), True) and bool(r["stable"])
    return ok


def p_check(records: list[dict], alpha2: float, p_bar: float) -> dict:
    """P(✓) at (α2, p̄): successes, trials (training seed × channel seed), its Wilson interval."""
    tr = [ok for t, ok in stats.trials(records).items() if t[1] == alpha2 and t[2] == p_bar]
    k, n = sum(tr), len(tr)
    lo, hi = stats.wilson_interval(k, n) if n else (math.nan, math.nan)
    return {"successes": k, "trials": n, "p": k / n if n else math.nan, "low": lo, "high": hi}


def _rollout(r: dict) -> tuple:
    return r["alpha2"], r["p_bar"], r["t_d"], tuple(r["x0"]), r["channel_seed"]


def relative_to(records: list[dict], reference: list[dict], field: str, seed: int = 0) -> dict:
    """``field`` of ``records`` over the same rollout's of ``reference`` (AQC's), on the rollouts where
    both are stable: the median ratio, its 95 % percentile-bootstrap interval resampling the
    training seeds (the rollouts when there is one), and the number of rollouts compared."""
    from scipy.stats import bootstrap

    ref = {_rollout(r): r[field] for r in reference if r["stable"] and r[field]}
    by_seed: dict = {}
    for r in records:
        den = ref.get(_rollout(r))
        if r["stable"] and den is not None and r[field] is not None:
            by_seed.setdefault(r.get("train_seed"), []).append(r[field] / den)
    groups = [np.asarray(v) for v in by_seed.values()]
    if not groups:
        return {"median": math.nan, "low": math.nan, "high": math.nan, "rollouts": 0}
    pooled = np.concatenate(groups)
    med = float(np.median(pooled))
    if len(groups) > 1:  # the seeds resampled: each resample's median of its seeds' pooled ratios
        stat, data, vectorized = stats.PooledMedian(groups), (np.arange(len(groups)),), True
    else:
        stat, data, vectorized = np.median, (pooled,), False
    if len(data[0]) < 2 or np.ptp(pooled) == 0:
        lo = hi = med
    else:
        ci = bootstrap(data, stat, vectorized=vectorized, n_resamples=BOOTSTRAP_REPS, method="percentile",
                       random_state=np.random.default_rng(seed)).confidence_interval
        lo, hi = float(ci.low), float(ci.high)
    return {"median": med, "low": lo, "high": hi, "rollouts": len(pooled)}


def row_stats(grid_records: list[dict], nominal_records: list[dict], walls: dict, spec: LearnersSpec,
              loss_levels: list[float], aqc_records: list[dict] | None = None) -> dict:
    """The statistics of one row (module docstring) from its records, its per-seed training walls
    and AQC's records on the same grid (for IAE and peak relative to AQC's)."""
    edges = seed_edges(grid_records, spec.edge_p_bar)
    ok = nominal_ok(nominal_records)
    e = [edges[s] for s in sorted(edges, key=lambda s: -1 if s is None else s)]
    out = {"seeds": len(e), "nominal_ok": sum(ok.values()), "edges": e,
           "edge_median": float(statistics.median(e)), "edge_min": min(e), "edge_max": max(e)}
    out["edge_iqm"], out["edge_iqm_low"], out["edge_iqm_high"] = iqm_interval(e)
    for p in loss_levels:
        out[f"p{p:g}"] = p_check(grid_records, spec.at_alpha2, p)
    if aqc_records is not None:
        out["iae_vs_aqc"] = relative_to(grid_records, aqc_records, "iae")
        out["peak_vs_aqc"] = relative_to(grid_records, aqc_records, "peak_norm")
    w = [walls[s] for s in sorted(walls)] if walls else []
    if w:
        out["wall_iqm"], out["wall_iqm_low"], out["wall_iqm_high"] = iqm_interval(w)
        out["wall_max"] = max(w)
    return out


def _walls(metrics: dict) -> dict:
    """Each training seed's share of the training wall: an ensemble member's is the ensemble's wall
    over its size. (Entries written before ``ensemble_size`` was recorded: the members of one ensemble
    are the row's ensemble entries that ended within a second of each other.)"""
    pols = metrics.get("policies", [])
    out = {}
    for p in pols:
        size = p.get("ensemble_size")
        if size is None:
            size = sum(bool(q.get("ensemble")) and abs(q["train_seconds"] - p["train_seconds"]) < 1.0
                       for q in pols) if p.get("ensemble") else 1
        out[p["train_seed"]] = p["train_seconds"] / max(size, 1)
    return out


def _load(run_dir: Path) -> tuple[list[dict], dict]:
    m = json.loads((run_dir / "metrics.json").read_text())
    return read_records(run_dir, m), m


def table(runs_dir: Path, spec: LearnersSpec, rows: list[tuple[str, str, str]]
          ) -> tuple[list[dict], dict, list[float]]:
    """The experiment's rows (algorithm, distribution, variant), recomputed from its run directories
    (``<name>/`` on the grid and ``<name>_nominal/``; ``baselines/`` for AQC and AC), every run's
    records for the maps (by :func:`panel` name), and the grid's loss levels p̄ > 0."""
    base, base_m = _load(runs_dir / "baselines")
    base_nom, _ = _load(runs_dir / "baselines_nominal")
    loss_levels = sorted({r["p_bar"] for r in base if r["p_bar"] > 0})
    aqc = [r for r in base if r["controller"] == "aqc"] or None
    out, maps = [], {}
    for c in BASELINES:
        sel = [r for r in base if r["controller"] == c]
        if sel:
            out.append({"algo": c, "distribution": "model-based", "variant": "",
                        **row_stats(sel, [r for r in base_nom if r["controller"] == c], {}, spec, loss_levels, aqc)})
            maps[c] = sel
    for algo, dist, variant in rows:
        name = row_name(algo, dist, variant)
        recs, m = _load(runs_dir / name)
        nom, _ = _load(runs_dir / f"{name}_nominal")
        out.append({"algo": algo, "distribution": dist, "variant": variant,
                    **row_stats(recs, nom, _walls(m), spec, loss_levels, aqc)})
        maps[panel(algo, dist, variant)] = recs
    return out, maps, loss_levels


# ------------------------------------------------------------------ outputs
def _ci(d: dict) -> str:
    return f"{d['p']:.2f} [{d['low']:.2f}, {d['high']:.2f}]"


def csv_rows(rows: list[dict], loss_levels: list[float]) -> list[dict]:
    """Flat rows of ``learners.csv``."""
    flat = []
    for r in rows:
        f = {k: r.get(k) for k in ("algo", "distribution", "variant", "seeds", "nominal_ok", "edge_median", "edge_min",
                                    "edge_max", "edge_iqm", "edge_iqm_low", "edge_iqm_high")}
        for p in loss_levels:
            d = r[f"p{p:g}"]
            f.update({f"p_check_{p:g}": d["p"], f"p_check_{p:g}_low": d["low"], f"p_check_{p:g}_high": d["high"],
                      f"trials_{p:g}": d["trials"]})
        for key in ("iae_vs_aqc", "peak_vs_aqc"):
            d = r.get(key) or {}
            f.update({key: d.get("median"), f"{key}_low": d.get("low"), f"{key}_high": d.get("high"),
                      f"{key}_rollouts": d.get("rollouts")})
        f.update({k: r.get(k) for k in ("wall_iqm", "wall_iqm_low", "wall_iqm_high", "wall_max")})
        f["edges"] = " ".join(f"{e:g}" for e in r["edges"])
        flat.append(f)
    return flat


def _ratio(d: dict | None) -> str:
    if not d or not d["rollouts"]:
        return "—"
    return f"{d['median']:.2f} [{d['low']:.2f}, {d['high']:.2f}]"


def row_label(algo: str, variant: str = "") -> str:
    """A table row's learner: ``SAC``, or ``SAC (history4)`` for a variant's row."""
    return algo.upper() + (f" ({variant})" if variant else "")


def markdown(rows: list[dict], loss_levels: list[float], spec: LearnersSpec, meta: dict) -> str:
    head = ["| learner | training distribution | seeds meeting nominal | α2 edge median [range] | edge IQM [95 % CI] | "
            + " | ".join(f"P(✓) α2 = {spec.at_alpha2:g}, p̄ = {p:g} [95 % Wilson]" for p in loss_levels)
            + " | IAE / AQC's, median [95 % CI] | peak / AQC's | training wall per seed (an ensemble's over its "
            "size), IQM [95 % CI] |",
            "|---|---|---|---|---|" + "---|" * len(loss_levels) + "---|---|---|"]
    for r in rows:
        wall = (f"{r['wall_iqm']:.0f} s [{r['wall_iqm_low']:.0f}, {r['wall_iqm_high']:.0f}]"
                if "wall_iqm" in r else "— (no training)")
        learner = row_label(r["algo"], r.get("variant", ""))
        head.append(f"| {learner} | {r['distribution']} | {r['nominal_ok']}/{r['seeds']} | "
                    f"{r['edge_median']:g} [{r['edge_min']:g}, {r['edge_max']:g}] | "
                    f"{r['edge_iqm']:.1f} [{r['edge_iqm_low']:.1f}, {r['edge_iqm_high']:.1f}] | "
                    + " | ".join(_ci(r[f"p{p:g}"]) for p in loss_levels)
                    + f" | {_ratio(r.get('iae_vs_aqc'))} | {_ratio(r.get('peak_vs_aqc'))} | {wall} |")
    a, p = spec.alpha2, spec.p_bar
    return "\n".join([
        "# Learners: is RL's fragility inherent, or an artefact of one recipe trained on the nominal plant?", "",
        f"Training distributions: nominal (the paper's); alpha2 (switch to α2 ~ U[{a[0]:g}, {a[1]:g}] at "
        f"t_d ~ U{{10..30}}); alpha2_loss (and p̄ ~ U[{p[0]:g}, {p[1]:g}] per episode); alpha2_loss_ack (and the "
        "learner observes η(k−1), (ηv)(k−1))"
        + "".join(f"; {label}: {', '.join(v.overrides)}" for label, v in spec.variants.items())
        + ". Edge: the largest α2 up to which every α2 is ✓ (stable for every "
        f"t_d and x0) at p̄ = {spec.edge_p_bar:g}, per training seed (0: ✗ at α2 = 1); IQM with a stratified-"
        "bootstrap interval (rliable). P(✓): over training seeds × channel seeds, Wilson interval "
        "(the seeds' own spread is wider than the interval says when seeds differ). IAE and peak ‖x‖ over AQC's: "
        "the median ratio over the grid's rollouts where both are stable, bootstrap interval over training "
        "seeds.", "",
        f"Run: `{meta.get('command', '')}`, commit {meta.get('commit', '?')}, {meta.get('machine', '')}, "
        f"{meta.get('date', '')}; training seeds {meta.get('train_seeds')}, {meta.get('n_seeds')} channel seeds "
        f"per p̄ > 0; {meta.get('trained', 0)} trained, {meta.get('cached', 0)} from the cache, "
        f"{meta.get('wall_seconds', 0):.0f} s in all.", "", *head, ""])


def _name(r: dict) -> str:
    return panel(r["algo"], r["distribution"], r.get("variant", ""))


def answer(rows: list[dict], loss_levels: list[float], spec: LearnersSpec) -> dict:
    """Whether any learner row reaches AQC's robustness (its P(✓) interval reaches AQC's P(✓) at
    every loss level, and its median edge AQC's edge), where, and at what training cost."""
    aqc = next((r for r in rows if r["algo"] == "aqc"), None)
    learners = [r for r in rows if is_learner(r["algo"])]
    if aqc is None or not learners:
        return {}
    def reaches(r, p):
        return r[f"p{p:g}"]["high"] >= aqc[f"p{p:g}"]["p"]
    best = {f"{p:g}": max(learners, key=lambda r, p=p: r[f"p{p:g}"]["p"]) for p in loss_levels}
    return {
        "aqc_edge": aqc["edge_median"],
        "aqc_p": {f"{p:g}": aqc[f"p{p:g}"]["p"] for p in loss_levels},
        "best": {k: {"row": _name(r), **r[f"p{k}"]} for k, r in best.items()},
        "reaching": [_name(r) for r in learners
                     if all(reaches(r, p) for p in loss_levels) and r["edge_median"] >= aqc["edge_median"]],
        "reaching_at": {f"{p:g}": [_name(r) for r in learners if reaches(r, p)] for p in loss_levels},
        "best_edge": max(r["edge_median"] for r in learners),
        "best_edge_rows": [_name(r) for r in learners if r["edge_median"] == max(x["edge_median"] for x in learners)],
        "wall_iqm": {_name(r): r.get("wall_iqm") for r in learners},
        "transient": {_name(r): {"iae": r["iae_vs_aqc"], "peak": r["peak_vs_aqc"]} for r in best.values()
                      if "iae_vs_aqc" in r},
    }


def render_answer(a: dict, spec: LearnersSpec) -> list[str]:
    """The summary's lines stating the answer from its numbers."""
    if not a:
        return []
    lines = ["## Learners against AQC (experiment=learners)", ""]
    for p, b in a["best"].items():
        lines.append(f"- α2 = {spec.at_alpha2:g}, p̄ = {p}: AQC P(✓) = {a['aqc_p'][p]:.2f}; best learner "
                     f"{b['row']} {b['p']:.2f} [{b['low']:.2f}, {b['high']:.2f}] ({b['successes']}/{b['trials']}); "
                     f"rows whose interval reaches AQC's: {', '.join(a['reaching_at'][p]) or 'none'}.")
    lines.append(f"- Table-1 edge (η ≡ 1): AQC {a['aqc_edge']:g}; best learner median {a['best_edge']:g} "
                 f"({', '.join(a['best_edge_rows'])}).")
    lines.append("- Answer: " + (f"{', '.join(a['reaching'])} reach AQC's robustness at every loss level and its edge"
                                 if a["reaching"] else "no learner row reaches AQC's robustness at every loss level "
                                 "and its edge"))
    for name, t in a.get("transient", {}).items():
        if not t["iae"]["rollouts"]:
            continue
        lines.append(f"- Transient of {name} where it and AQC are both stable ({t['iae']['rollouts']} rollouts): "
                     f"IAE {_ratio(t['iae'])}, peak {_ratio(t['peak'])} × AQC's (median [95 % CI]).")
    walls = {k: v for k, v in a["wall_iqm"].items() if v is not None}
    if walls:
        lines.append("- Cost: training wall per seed (IQM) " + ", ".join(f"{k} {v:.0f} s" for k, v in walls.items())
                     + "; AQC needs no training.")
    return [*lines, ""]


def write_outputs(out: Path, rows: list[dict], maps: dict, loss_levels: list[float], spec: LearnersSpec,
                  meta: dict) -> dict[str, Path]:
    """``learners.csv``, ``learners.md``, ``learners.json`` and ``learners.png`` into ``out``."""
    import matplotlib.pyplot as plt
    import pandas as pd

    from rl_vs_aqc.report import figures

    paths = {"csv": out / "learners.csv", "md": out / "learners.md", "json": out / "learners.json",
             "png": out / "learners.png"}
    with atomic_write(paths["csv"]) as tmp:
        pd.DataFrame(csv_rows(rows, loss_levels)).to_csv(tmp, index=False, float_format="%.6g")
    a = answer(rows, loss_levels, spec)
    write_text(paths["md"], markdown(rows, loss_levels, spec, meta) + "\n" + "\n".join(render_answer(a, spec)))
    write_json(paths["json"], {"meta": meta, "spec": dataclasses.asdict(spec), "rows": rows, "answer": a})
    dists = [d for d in DISTRIBUTIONS if d in spec.distributions
             or any(d in v.distributions for v in spec.variants.values())]
    fig = figures.robustness_maps({k: stats.cells([{**r, "controller": k} for r in recs]) for k, recs in maps.items()},
                                  list(spec.algos), dists, spec.variant_panels())
    with atomic_write(paths["png"]) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return paths
