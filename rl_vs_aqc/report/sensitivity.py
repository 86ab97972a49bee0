"""``experiment=sensitivity``: which of the paper's unstated choices give its Table 1.

Every combination of the initial gain ``controller.K0`` ∈ {0, K_g}, the divergence bound
``eval.x_div``, the horizon ``eval.horizon``, ``controller.Q``, ``controller.gamma`` and the tail
tolerance ``eval.tol`` (and ``quantizer.j_min``, ``quantizer.m_phi`` one at a time around the
defaults) is scored on the Table-1 grid (α2 × t_d × x0, η ≡ 1, AQC and AC) against the paper's
Table 1 (tab. T1: RL ✓ for α2 ≤ 2, AQC ✓ up to 18, AC ✓ for all 20).

What is shared: x_div and tol act only on the verdict (SPEC §6: stable ⇔ every state finite,
max‖x‖ < x_div, tail max‖x‖ ≤ tol) of a trajectory that does not depend on them: a plant
that stays below x_div evolves exactly as with x_div = ∞, and one that crosses it is unstable
either way. The horizon does not change the trajectory either (it truncates it). So the grid is
rolled out once per (K0, Q, γ) with x_div = ∞ at the longest horizon, and each trajectory's
peak and tail are thresholded afterwards for every x_div, tol and horizon (its prefix).
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import torch

from rl_vs_aqc.config import SENSITIVITY_KEYS as KEYS
from rl_vs_aqc.config import RunConfig, SensitivitySpec
from rl_vs_aqc.verdicts import tail_length

# tab. T1 of the paper, α2 = 1..20 (its "…" columns continue the pattern: RL ✗, AQC and AC ✓)
PAPER_ROWS = {"ddpg": "✓✓" + "✗" * 18, "aqc": "✓" * 18 + "✗✗", "ac": "✓" * 20}
PAPER_ALPHA2 = tuple(float(a) for a in range(1, 21))
def _combo_config(cfg: RunConfig, design_gain: list, K0: str, Q: float, gamma: float, horizon: int,
                  quantizer: dict | None = None) -> RunConfig:
    """``cfg`` on the Table-1 grid (η ≡ 1) with one (K0, Q, γ), x_div = ∞, trajectories kept."""
    c = dataclasses.replace(cfg.controller, K0=None if K0 == "zero" else [list(design_gain)], Q=[[Q]], gamma=gamma)
    ev = dataclasses.replace(cfg.eval, horizon=horizon, x_div=math.inf, trajectories=True, tb_traces=0, n_seeds=1)
    q = dataclasses.replace(cfg.quantizer, **(quantizer or {}))
    return dataclasses.replace(cfg, controllers=("aqc", "ac"), experiment=None, p_bar=(0.0,), controller=c,
                               eval=ev, quantizer=q)


def design_gain(cfg: RunConfig, Q: float, gamma: float) -> list[float]:
    """K_g of the AQC design (Theorem 1) with Q = q·I and γ, for ``controller.K0 = K_g``."""
    from rl_vs_aqc.envs.build import nominal_design

    c = dataclasses.replace(cfg, controller=dataclasses.replace(cfg.controller, Q=[[Q]], gamma=gamma))
    return nominal_design(c).K_g[0].flatten().tolist()


def trajectory_stats(x: torch.Tensor, horizons: tuple[int, ...], tail_fraction: float) -> dict[int, dict]:
    """Per horizon H (a prefix of the rollouts ``x`` (N, H_max+1, n)): each rollout's ``finite``,
    ``peak`` (max‖x(k)‖, k ≤ H) and ``tail`` (max over the last ⌈tail_fraction·H⌉ states)."""
    norms = torch.linalg.vector_norm(x, dim=-1)
    out = {}
    for H in horizons:
        nh = norms[:, : H + 1]
        clean = nh.nan_to_num(math.inf)
        out[H] = {"finite": torch.isfinite(nh).all(1), "peak": clean.amax(1),
                  "tail": clean[:, -tail_length(H, tail_fraction):].amax(1)}
    return out


def stable(st: dict, x_div: float, tol: float) -> torch.Tensor:
    """The verdict (SPEC §6) from a rollout's x_div-free statistics."""
    return st["finite"] & (st["peak"] < x_div) & (st["tail"] <= tol)


CONTROLLERS = ("aqc", "ac")


def cell_index(records: list[dict], alphas: tuple[float, ...]) -> torch.Tensor:
    """(controller, α2) → the indices of its rollouts (every t_d and x0): a (2, len(alphas), k) tensor."""
    groups: dict = {}
    for i, r in enumerate(records):
        groups.setdefault((r["controller"], r["alpha2"]), []).append(i)
    return torch.tensor([[groups[(c, a)] for a in alphas] for c in CONTROLLERS])


def score(ok: torch.Tensor, peak: torch.Tensor, G: torch.Tensor, alphas: tuple[float, ...]) -> dict:
    """A setting's rows from its per-rollout verdicts ``ok`` and peaks: per controller the ✓/✗ string
    over α2 (✓: every t_d and x0 stable), the edge, and (both) the largest peak of the ✓ cells'
    rollouts and the cells equal to the paper's."""
    cells = ok[G].all(-1)  # (2, A)
    peaks = torch.where(cells.unsqueeze(-1), peak[G], torch.zeros(())).amax()
    out = {"max_stable_peak": float(peaks), "matches": 0}
    for c, row_ok in zip(CONTROLLERS, cells.tolist(), strict=True):
        cells_c = "".join("✓" if v else "✗" for v in row_ok)
        out.update({f"{c}_row": cells_c, f"{c}_edge": edge(cells_c, alphas)})
        out["matches"] += matches(cells_c, c, alphas)
    return out


def edge(cells: str, alphas: tuple[float, ...]) -> float:
    """The largest α2 with every smaller one ✓ (0 when the first is ✗)."""
    e = 0.0
    for c, a in zip(cells, alphas, strict=True):
        if c != "✓":
            break
        e = a
    return e


def matches(cells: str, controller: str, alphas: tuple[float, ...]) -> int:
    """How many cells equal the paper's Table 1 at the same α2 (only α2 of 1..20 count)."""
    paper = dict(zip(PAPER_ALPHA2, PAPER_ROWS[controller], strict=True))
    return sum(c == paper[a] for c, a in zip(cells, alphas, strict=True) if a in paper)


def sweep(cfg: RunConfig, spec: SensitivitySpec, evaluate) -> list[dict]:
    """Every setting's row: the 6-key product, then j_min and m_phi one at a time at the defaults
    (K0 = 0, the longest horizon's prefix of cfg.eval.horizon, cfg's Q, γ, x_div, tol).
    ``evaluate(cfg) -> Evaluation`` is :func:`rl_vs_aqc.run.evaluate.evaluate`."""
    alphas = tuple(cfg.alpha2)
    H_max = max(spec.horizon)
    out: list[dict] = []
    q_def = 1.0 if cfg.controller.Q is None else float(cfg.controller.Q[0][0])
    default = {"K0": "zero" if cfg.controller.K0 is None else "K_g", "Q": q_def, "gamma": cfg.controller.gamma,
               "horizon": cfg.eval.horizon, "x_div": cfg.eval.x_div, "tol": cfg.eval.tol}

    def rows_of(ev, settings, extra):
        G = cell_index(ev.records, alphas)
        stats = trajectory_stats(ev.traj["x"], tuple(sorted({s["horizon"] for s in settings})), cfg.eval.tail_fraction)
        return [{**s, **extra, **score(stable(stats[s["horizon"]], s["x_div"], s["tol"]), stats[s["horizon"]]["peak"],
                                        G, alphas),
                 "default": "varied" not in extra and all(s[k] == default[k] for k in KEYS)} for s in settings]

    for K0, Q, gamma in itertools.product(spec.K0, spec.Q, spec.gamma):
        ev = evaluate(_combo_config(cfg, design_gain(cfg, Q, gamma), K0, Q, gamma, H_max))
        settings = [{"K0": K0, "x_div": xd, "horizon": H, "Q": Q, "gamma": gamma, "tol": tol}
                    for xd, H, tol in itertools.product(spec.x_div, spec.horizon, spec.tol)]
        out += rows_of(ev, settings, {"j_min": cfg.quantizer.j_min, "m_phi": cfg.quantizer.m_phi})
    base = {k: default[k] for k in KEYS}
    for key, values in (("j_min", spec.j_min), ("m_phi", spec.m_phi)):
        for v in values:
            ev = evaluate(_combo_config(cfg, design_gain(cfg, base["Q"], base["gamma"]), base["K0"], base["Q"],
                                        base["gamma"], base["horizon"], quantizer={key: v}))
            out += rows_of(ev, [base], {"j_min": cfg.quantizer.j_min, "m_phi": cfg.quantizer.m_phi, key: v,
                                        "varied": key})
    return out


def rl_rows(cfg: RunConfig, evaluate, is_cached) -> list[dict]:
    """The cached DDPG seeds' Table-1 rows (η ≡ 1, the run's own verdict) scored against the
    paper's RL row; seeds not in the cache are left out (this experiment never trains)."""
    lcfg = cfg.for_learner("ddpg")
    seeds = [s for s in cfg.train_seeds if is_cached(dataclasses.replace(lcfg, seed=s))]
    if not seeds:
        return []
    ev_cfg = dataclasses.replace(cfg.eval, trajectories=False, tb_traces=0, n_seeds=1)
    ev = evaluate(dataclasses.replace(lcfg, controllers=("ddpg",), experiment=None, p_bar=(0.0,),
                                      seeds=tuple(seeds), eval=ev_cfg))
    alphas = tuple(cfg.alpha2)
    out = []
    for s in seeds:
        ok = {a: all(r["stable"] for r in ev.records if r["train_seed"] == s and r["alpha2"] == a) for a in alphas}
        cells = "".join("✓" if ok[a] else "✗" for a in alphas)
        out.append({"train_seed": s, "rl_row": cells, "rl_edge": edge(cells, alphas),
                    "matches": matches(cells, "ddpg", alphas), "of": sum(a in PAPER_ALPHA2 for a in alphas)})
    return out


def _fmt_key(k: str, v) -> str:
    if k == "x_div":
        return "∞" if math.isinf(v) else f"1e{round(math.log10(v))}"
    return f"{v:g}" if isinstance(v, float) else str(v)


def markdown(rows: list[dict], rl: list[dict], spec: SensitivitySpec, cfg: RunConfig, seconds: float) -> str:
    """``sensitivity.md``: the default setting, the closest settings, each key's effect, the RL row."""
    cols = [*KEYS, "j_min", "m_phi"]
    head = "| " + " | ".join(cols) + " | AQC row | AC row | AQC edge | AC edge | max ‖x‖ of ✓ cells | matches /40 |"
    sep = "|" + "---|" * (len(cols) + 6)

    def line(r):
        return ("| " + " | ".join(_fmt_key(k, r[k]) for k in cols)
                + f" | {r['aqc_row']} | {r['ac_row']} | {r['aqc_edge']:g} | {r['ac_edge']:g} | "
                  f"{r['max_stable_peak']:.3g} | {r['matches']} |")
    best = max(r["matches"] for r in rows)
    closest = sorted((r for r in rows if r["matches"] == best), key=lambda r: r["max_stable_peak"])
    default = [r for r in rows if r["default"]]
    paper = f"AQC {PAPER_ROWS['aqc']}, AC {PAPER_ROWS['ac']}, RL {PAPER_ROWS['ddpg']}"
    L = ["# Sensitivity: which unstated choices give the paper's Table 1", "",
         f"Table-1 grid: α2 = {', '.join(f'{a:g}' for a in cfg.alpha2)} × t_d {list(cfg.t_d)} × {len(cfg.x0)} x0, "
         f"η ≡ 1, AQC and AC; {len(rows)} settings, scored against the paper's Table 1 ({paper}); "
         "the paper's '…' columns (6–17) are read as the pattern they continue. Rolled out once per (K0, Q, γ) "
         "(and per quantizer variant) with x_div = ∞ at the longest horizon; x_div, tol and the horizon are "
         f"thresholds on each trajectory's peak and tail afterwards. {seconds:.0f} s in all.", "",
         "## Default setting", "", head, sep, *[line(r) for r in default], "",
         f"## Closest settings ({len(closest)} with {best}/40 cells equal to the paper's, smallest transient "
         "first)", "",
         head, sep, *[line(r) for r in closest], "",
         "## Each key with the others at their defaults", "", head, sep]
    base = default[0] if default else None
    if base is not None:
        for k in [*KEYS, "j_min", "m_phi"]:
            for r in rows:
                others = all(r[o] == base[o] for o in [*KEYS, "j_min", "m_phi"] if o != k)
                if others and r[k] != base[k]:
                    L.append(line(r))
    L.append("")
    if rl:
        L += ["## The RL row: cached DDPG seeds against the paper's RL row", "",
              "| training seed | RL row | edge | cells equal to the paper's |", "|---|---|---|---|"]
        L += [f"| {r['train_seed']} | {r['rl_row']} | {r['rl_edge']:g} | {r['matches']}/{r['of']} |" for r in rl]
        L.append("")
    return "\n".join(L)


def implication(rows: list[dict]) -> dict:
    """The closest settings and what they imply: the smallest transient their ✓ cells allow."""
    best = max(r["matches"] for r in rows)
    closest = sorted((r for r in rows if r["matches"] == best), key=lambda r: r["max_stable_peak"])
    default = next((r for r in rows if r["default"]), None)
    keep = [*KEYS, "j_min", "m_phi", "aqc_row", "ac_row", "aqc_edge", "ac_edge", "max_stable_peak", "matches"]
    return {"best_matches": best, "n_closest": len(closest), "exact": best == 40,
            "closest": {k: closest[0][k] for k in keep},
            "default": None if default is None else {k: default[k] for k in keep}}


def figure(rows: list[dict], spec: SensitivitySpec, default: dict):
    """``sensitivity.png``: AQC's and AC's α2 edges against x_div, a line per K0 × horizon (Q, γ and
    tol at their defaults)."""
    import matplotlib.pyplot as plt

    xs = sorted(spec.x_div)
    pos = [math.log10(x) if math.isfinite(x) else math.log10(max(v for v in xs if math.isfinite(v))) + 2 for x in xs]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for ax, c in zip(axes, CONTROLLERS, strict=True):
        for (i, K0), (j, H) in itertools.product(enumerate(spec.K0), enumerate(spec.horizon)):
            sel = {r["x_div"]: r[f"{c}_edge"] for r in rows if "varied" not in r and r["K0"] == K0 and r["horizon"] == H
                   and r["Q"] == default["Q"] and r["gamma"] == default["gamma"] and r["tol"] == default["tol"]}
            ax.plot(pos, [sel.get(x, math.nan) for x in xs], marker="os^v"[i % 4], ms=4 + 2 * j,
                    ls=("-", "--", ":")[j % 3], mfc="none" if j else None, label=f"K0 = {K0}, horizon {H}")
        ax.axhline({"aqc": 18, "ac": 20}[c], color="k", ls=":", lw=1, label="paper's edge")
        ax.set_xticks(pos, [_fmt_key("x_div", x) for x in xs], rotation=60, fontsize=7)
        ax.set_xlabel("x_div")
        ax.set_title(f"{c.upper()}: α2 edge (Q = {default['Q']:g}, γ = {default['gamma']:g}, tol = {default['tol']:g})")
    axes[0].set_ylabel("largest α2 with every smaller one ✓")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    return fig
