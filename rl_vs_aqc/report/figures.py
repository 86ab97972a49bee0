"""The paper's Fig. 5 and Fig. 6 and the robustness heat map, drawn with matplotlib (Agg) from
the records and trajectories of an evaluation. Each function returns the Figure."""

from __future__ import annotations

import textwrap

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402

from rl_vs_aqc.report.stats import Cell  # noqa: E402

NAMES = {"aqc": "AQC", "ddpg": "DDPG", "ac": "AC"}
STYLES = ("-", "--", ":", "-.")


def _rows(records: list[dict], train_seed: int | None = None, **match) -> list[int]:
    """Indices of the records matching ``match``; DDPG's only for ``train_seed`` (its first if None)."""
    sel = [i for i, r in enumerate(records) if all(r.get(k) == v for k, v in match.items())]
    if sel and records[sel[0]]["controller"] == "ddpg":
        ts = train_seed if train_seed is not None else records[sel[0]]["train_seed"]
        sel = [i for i in sel if records[i]["train_seed"] == ts]
    return sel


def _legend(fig: Figure, t_ds: list[int], x0s: list[list[float]], colors) -> None:
    handles = [Line2D([], [], color=colors[j], label=f"t_d = {t}") for j, t in enumerate(t_ds)]
    handles += [Line2D([], [], color="k", ls=STYLES[i % len(STYLES)], label=f"x0 = {x}") for i, x in enumerate(x0s)]
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=8, frameon=False)


def _axes_values(records: list[dict]) -> tuple[list[int], list[list[float]]]:
    t_ds = sorted({r["t_d"] for r in records})
    x0s = [list(x) for x in dict.fromkeys(tuple(r["x0"]) for r in records)]
    return t_ds, x0s


def fig5(records: list[dict], x: torch.Tensor, controllers: tuple[str, ...] = ("aqc", "ddpg"),
         steps: int | None = None, train_seed: int | None = None) -> Figure:
    """Fig. 5: a row per controller (AQC top, DDPG bottom), x1 and x2 over k, a colour per t_d, a
    line style per x0, each switch marked by a dotted line in its t_d's colour. ``x`` (N, H+1, n)
    is indexed like ``records``; DDPG is drawn for ``train_seed`` (the first one if None)."""
    t_ds, x0s = _axes_values(records)
    H = x.shape[1] - 1
    steps = min(H, steps if steps is not None else max(t_ds) + 50)
    k = np.arange(steps + 1)
    colors = plt.cm.viridis(np.linspace(0, 0.9, len(t_ds)))
    n = x.shape[-1]
    fig, axes = plt.subplots(len(controllers), n, figsize=(5.2 * n, 3.0 * len(controllers) + 0.6),
                             sharex=True, squeeze=False)
    for row, c in enumerate(controllers):
        sel = _rows(records, train_seed, controller=c)
        for col in range(n):
            ax = axes[row, col]
            for i in sel:
                r = records[i]
                j, s = t_ds.index(r["t_d"]), x0s.index(list(r["x0"]))
                ax.plot(k, x[i, : steps + 1, col].numpy(), color=colors[j], ls=STYLES[s % len(STYLES)], lw=1.1)
            for j, t in enumerate(t_ds):
                ax.axvline(t, color=colors[j], ls=":", lw=0.8)
            ax.axhline(0, color="0.6", lw=0.5)
            stable = sum(records[i]["stable"] for i in sel)
            ax.set_title(f"{NAMES[c]}: x{col + 1}(k), η ≡ 1 ({stable}/{len(sel)} stable)", fontsize=10)
            ax.set_ylabel(f"x{col + 1}")
        axes[-1, 0].set_xlabel("k")
        axes[-1, -1].set_xlabel("k")
    _legend(fig, t_ds, x0s, colors)
    fig.suptitle(f"Fig. 5: switch A → A_w at t_d (α2 = {records[0]['alpha2']:g}); dotted lines mark t_d")
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    return fig


def fig6(records: list[dict], x: torch.Tensor, controllers: tuple[str, ...] = ("aqc", "ddpg"),
         tol: float = 0.1, x_div: float = 1e6, channel_seed: int = 0, train_seed: int | None = None) -> Figure:
    """Fig. 6: a row per controller, a column per p̄ > 0; ‖x(k)‖ on a log scale for every t_d
    (colour) and x0 (line style) with one channel realisation, the tolerance and the switches marked."""
    t_ds, x0s = _axes_values(records)
    p_bars = sorted({r["p_bar"] for r in records if r["p_bar"] > 0})
    colors = plt.cm.viridis(np.linspace(0, 0.9, len(t_ds)))
    norms = torch.linalg.vector_norm(x, dim=-1).clamp(1e-6, x_div).numpy()
    k = np.arange(x.shape[1])
    fig, axes = plt.subplots(len(controllers), len(p_bars), figsize=(4.6 * len(p_bars), 3.1 * len(controllers) + 0.6),
                             sharex=True, sharey=True, squeeze=False)
    for row, c in enumerate(controllers):
        for col, p in enumerate(p_bars):
            ax = axes[row, col]
            sel = _rows(records, train_seed, controller=c, p_bar=p, channel_seed=channel_seed)
            for i in sel:
                r = records[i]
                j, s = t_ds.index(r["t_d"]), x0s.index(list(r["x0"]))
                ax.semilogy(k, norms[i], color=colors[j], ls=STYLES[s % len(STYLES)], lw=1.0)
            for j, t in enumerate(t_ds):
                ax.axvline(t, color=colors[j], ls=":", lw=0.8)
            ax.axhline(tol, color="r", lw=0.8, ls="--")
            stable = sum(records[i]["stable"] for i in sel)
            loss = np.mean([records[i]["loss_rate"] for i in sel])
            ax.set_title(f"{NAMES[c]}, p̄ = {p:g} (lost {loss:.0%}; {stable}/{len(sel)} stable)", fontsize=10)
            if col == 0:
                ax.set_ylabel("‖x(k)‖")
            if row == len(controllers) - 1:
                ax.set_xlabel("k")
    _legend(fig, t_ds, x0s, colors)
    fig.suptitle(f"Fig. 6: packet loss, α2 = {records[0]['alpha2']:g}, channel seed {channel_seed}; "
                 f"red dashed: tol = {tol:g}; ‖x‖ drawn in [1e-6, x_div]")
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    return fig


def _map_panel(ax, cells: dict[tuple, Cell], key: str, alphas: list[float], p_bars: list[float], title: str):
    """One P(✓) heat map over α2 × p̄ of ``cells``' controller ``key``."""
    P = np.full((len(alphas), len(p_bars)), np.nan)
    for (cc, a, p), cell in cells.items():
        if cc == key:
            P[alphas.index(a), p_bars.index(p)] = cell.p
    im = ax.imshow(P, cmap="RdYlGn", vmin=0, vmax=1, aspect="auto", origin="lower")
    for i in range(len(alphas)):
        for j in range(len(p_bars)):
            if np.isfinite(P[i, j]):
                ax.text(j, i, f"{P[i, j]:.2f}", ha="center", va="center", fontsize=6.5)
    ax.set_xticks(range(len(p_bars)), [f"{p:g}" for p in p_bars])
    ax.set_yticks(range(len(alphas)), [f"{a:g}" for a in alphas])
    ax.set_xlabel("p̄")
    ax.set_title(title, fontsize=9)
    return im


def _axes_of(cells: dict[tuple, Cell]) -> tuple[list[float], list[float]]:
    return sorted({k[1] for k in cells}), sorted({k[2] for k in cells})


def robustness(grid: dict[tuple, Cell], controllers: tuple[str, ...] = ("ddpg", "aqc", "ac")) -> Figure:
    """Heat map of P(✓) (stable for every t_d and x0) over α2 × p̄, a panel per controller."""
    controllers = tuple(c for c in controllers if any(k[0] == c for k in grid))
    alphas, p_bars = _axes_of(grid)
    fig, axes = plt.subplots(1, len(controllers), figsize=(2.6 * len(controllers) + 1.2, 0.32 * len(alphas) + 1.6),
                             sharey=True, squeeze=False)
    im = None
    for ax, c in zip(axes[0], controllers, strict=True):
        im = _map_panel(ax, grid, c, alphas, p_bars, "RL (DDPG)" if c == "ddpg" else NAMES[c])
    axes[0, 0].set_ylabel("α2")
    fig.colorbar(im, ax=axes[0].tolist(), label="P(stable for every t_d and x0)", shrink=0.8)
    return fig


def robustness_maps(panels: dict[str, dict[tuple, Cell]], algos: list[str], distributions: list[str],
                    extra_titles: dict[str, str] | None = None) -> Figure:
    """``learners.png``: a P(✓) map over α2 × p̄ per learner (row) and training distribution (column),
    over training seeds × channel seeds; the extra panels (the variants' rows, ``extra_titles``: name →
    title) after them, a row of as many as there are columns; AQC's and AC's in the last row. ``panels``
    maps ``"<algo>/<distribution>"`` (and ``"aqc"``, ``"ac"``) to its cells, keyed by that name."""
    base = [c for c in ("aqc", "ac") if c in panels]
    extra_titles = extra_titles or {}
    extra = [k for k in extra_titles if k in panels]
    ncol = max(len(distributions), len(base), 1)
    n_extra = -(-len(extra) // ncol)
    nrow = len(algos) + n_extra + (1 if base else 0)
    alphas, p_bars = _axes_of(next(iter(panels.values())))
    width, height = 2.3 * ncol + 1.2, (0.2 * len(alphas) + 1.0) * nrow
    fig, axes = plt.subplots(nrow, ncol, figsize=(width, height), sharey=True, squeeze=False)
    im = None
    for i, a in enumerate(algos):
        for j, d in enumerate(distributions):
            key = f"{a}/{d}"
            if key in panels:
                im = _map_panel(axes[i, j], panels[key], key, alphas, p_bars, f"{a.upper()} · {d}")
            else:
                axes[i, j].axis("off")
        for j in range(len(distributions), ncol):
            axes[i, j].axis("off")
    for k in range(n_extra * ncol):
        ax = axes[len(algos) + k // ncol, k % ncol]
        if k < len(extra):
            im = _map_panel(ax, panels[extra[k]], extra[k], alphas, p_bars, extra_titles[extra[k]])
        else:
            ax.axis("off")
    for j in range(ncol):
        if base and j < len(base):
            im = _map_panel(axes[-1, j], panels[base[j]], base[j], alphas, p_bars, NAMES[base[j]])
        elif base:
            axes[-1, j].axis("off")
    for row in axes:
        row[0].set_ylabel("α2")
    # the title wrapped to the figure's width, the margins in inches: a one-column figure (one
    # learner's rows) keeps its title and α2 labels inside it
    title = textwrap.fill("P(✓) over training seeds × channel seeds: each learner by its training "
                          "distribution; AQC and AC", width=int(14 * width))
    lines = title.count("\n") + 1
    fig.suptitle(title, fontsize=9, y=1 - 0.08 / height)
    fig.subplots_adjust(top=1 - (0.5 + 0.16 * lines) / height, bottom=0.5 / height, left=0.55 / width,
                        right=1 - 0.3 / width, hspace=0.3, wspace=0.25)
    fig.colorbar(im, ax=axes.ravel().tolist(), label="P(stable for every t_d and x0)", shrink=0.6)
    return fig
