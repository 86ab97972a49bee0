"""The paper's claims (SPEC §7) beside our evidence, computed from the report's run directories
(their ``metrics.json`` and records) into ``summary.json`` and rendered as ``summary.md``."""

from __future__ import annotations

import json
import math
import statistics
from pathlib import Path

from rl_vs_aqc.file_formats import read_records
from rl_vs_aqc.report import stats
from rl_vs_aqc.report.tables import LABELS

PAPER_EDGES = {"ddpg": 2, "aqc": 18, "ac": 20}


def _median(vals: list) -> float | None:
    vals = [v for v in vals if v is not None]
    return float(statistics.median(vals)) if vals else None


def _primary(records: list[dict]) -> list[dict]:
    """AQC/AC records and DDPG's first training seed."""
    seeds = [r["train_seed"] for r in records if r["controller"] == "ddpg"]
    return [r for r in records if r["controller"] != "ddpg" or r["train_seed"] == (seeds[0] if seeds else None)]


def _peak(r: dict, key: str) -> float:
    return r[key] if r[key] is not None else math.inf


def switch_evidence(records: list[dict]) -> dict:
    """Fig. 5 data: per controller and t_d the stable count, the largest peak ‖x‖ and the largest
    peak after the switch (max_{k ≥ t_d} ‖x(k)‖) over x0."""
    out = {}
    primary = _primary(records)
    for c in dict.fromkeys(r["controller"] for r in records):
        rs = [r for r in primary if r["controller"] == c]
        by_td = {}
        for t in sorted({r["t_d"] for r in rs}):
            sel = [r for r in rs if r["t_d"] == t]
            by_td[str(t)] = {"stable": sum(r["stable"] for r in sel), "n": len(sel),
                             "max_peak_norm": max(_peak(r, "peak_norm") for r in sel),
                             "max_peak_after_switch": max(_peak(r, "peak_after_switch") for r in sel)}
        peaks = [v["max_peak_after_switch"] for v in by_td.values()]
        out[c] = {"by_t_d": by_td, "stable": sum(v["stable"] for v in by_td.values()),
                  "n": sum(v["n"] for v in by_td.values()),
                  "peak_non_increasing_in_t_d": all(a >= b for a, b in zip(peaks, peaks[1:]))}
    return out


def nominal_evidence(records: list[dict]) -> dict:
    """On the nominal plant: per controller the median settling step, the median overshoot
    (peak ‖x‖ / ‖x0‖) and the median IAE, and the same per x0."""
    out = {}
    primary = _primary(records)
    for c in dict.fromkeys(r["controller"] for r in records):
        rs = [r for r in primary if r["controller"] == c]
        def over(r):
            n0 = math.hypot(*r["x0"])
            return None if r["peak_norm"] is None else r["peak_norm"] / n0
        out[c] = {"stable": sum(r["stable"] for r in rs), "n": len(rs),
                  "median_settling_step": _median([r["settling_step"] for r in rs]),
                  "median_overshoot": _median([over(r) for r in rs]),
                  "median_iae": _median([r["iae"] for r in rs]),
                  "per_x0": [{"x0": r["x0"], "settling_step": r["settling_step"], "overshoot": over(r),
                              "iae": r["iae"]} for r in rs]}
    return out


def table1_evidence(records: list[dict], cells: dict[tuple, stats.Cell]) -> dict:
    """Per controller the ✓ set over α2 with η ≡ 1, its edge beside the paper's, and the order
    RL ⊆ AQC ⊆ AC; ``cells`` is :func:`stats.cells` of ``records``."""
    grid = {k: v for k, v in cells.items() if k[2] == 0.0}
    ctrls = [c for c in ("ddpg", "aqc", "ac") if any(k[0] == c for k in grid)]
    checks = {c: {a: cell.check for (cc, a, _), cell in grid.items() if cc == c} for c in ctrls}
    out = {c: {"edge": stats.edge(checks[c]), "paper_edge": PAPER_EDGES[c],
               "stable_alpha2": sorted(a for a, ok in checks[c].items() if ok)} for c in ctrls}
    for c in ctrls:
        # how the unstable rollouts failed: crossed x_div (diverged) or stayed bounded off the tolerance
        bad = [r for r in records if r["controller"] == c and r["p_bar"] == 0.0 and not r["stable"]]
        out[c]["unstable_rollouts"] = len(bad)
        out[c]["unstable_diverged"] = sum(r["diverged_step"] is not None for r in bad)
        if c == "ddpg":  # each training seed's own ✓ over α2, as if it were the only agent
            per_seed: dict[int, dict[float, bool]] = {}
            for (cc, a, p, s, _), ok in stats.trials(records).items():
                if cc == c and p == 0.0:
                    per_seed.setdefault(s, {})[a] = per_seed.get(s, {}).get(a, True) and ok
            out[c]["edge_per_seed"] = {str(s): stats.edge(per_seed[s]) for s in sorted(per_seed)}
    sets = [set(out[c]["stable_alpha2"]) for c in ("ddpg", "aqc", "ac") if c in out]
    out["order_holds"] = all(a <= b for a, b in zip(sets, sets[1:]))
    return out


def loss_evidence(grid: dict[tuple, stats.Cell], alpha2: float) -> dict:
    """Per p̄ > 0 and controller: P(✓) with its Wilson interval at ``alpha2`` (Fig. 6's plant) and
    P(✓) averaged over the α2 grid; ``grid`` is :func:`stats.cells` of Table 1's records."""
    out: dict = {}
    for p in sorted({k[2] for k in grid if k[2] > 0}):
        row = {}
        for c in ("ddpg", "aqc", "ac"):
            cs = [cell for k, cell in grid.items() if k[0] == c and k[2] == p]
            if not cs:
                continue
            at = grid.get((c, alpha2, p))
            row[c] = {"trials": at.trials, "p": at.p, "low": at.low, "high": at.high,
                      "mean_p_over_alpha2": sum(x.p for x in cs) / len(cs)} if at else None
        out[f"{p:g}"] = row
    holds = [v["aqc"]["p"] >= v["ddpg"]["p"] for v in out.values() if v.get("aqc") and v.get("ddpg")]
    return {"alpha2": alpha2, "by_p_bar": out, "aqc_at_least_ddpg_everywhere": all(holds) if holds else None}


def build(report_dir: Path, meta: dict) -> dict:
    """Every number of the summary, read from the report's run directories."""
    runs = Path(report_dir) / "runs"
    m = {name: json.loads((runs / name / "metrics.json").read_text()) for name in ("fig5", "fig6", "table1")}
    fig5 = read_records(runs / "fig5", m["fig5"])
    t1 = read_records(runs / "table1", m["table1"])
    t1_cells = stats.cells(t1)
    design = m["fig6"]["design"]  # Fig. 6's plant (α2 of the figures); table1's σ̄_A spans every α2
    p_fig6 = m["fig6"]["config"]["p_bar"]
    tested = sorted({p for p in (p_fig6 if isinstance(p_fig6, list) else [p_fig6]) if p > 0})
    alpha_fig = m["fig5"]["config"]["alpha2"]
    alpha_fig = alpha_fig[0] if isinstance(alpha_fig, list) else alpha_fig
    return {
        "switch": switch_evidence(fig5),
        "nominal": nominal_evidence(read_records(runs / "fig5" / "nominal")),
        "fig6": switch_evidence(read_records(runs / "fig6", m["fig6"])),
        "table1": table1_evidence(t1, t1_cells),
        "loss": loss_evidence(t1_cells, float(alpha_fig)),
        "certificate": {"max_guaranteed_p_bar": design["max_guaranteed_p_bar"], "sigma_A": design["sigma_A"],
                        "tested_p_bar": tested,
                        "certified": {f"{p:g}": p < design["max_guaranteed_p_bar"] for p in tested}},
        "design": {k: design[k] for k in ("K_g", "P", "eps")},
        "policies": m["table1"].get("ddpg_policies", []),
        "configs": {name: mm["config"] for name, mm in m.items()},
        "meta": meta,
        "learners": learners_section(report_dir),
        "certificates": _read_json(runs / "table1" / "certificates.json"),
        "sensitivity": _read_json(runs / "sensitivity" / "sensitivity.json"),
    }


def _read_json(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.is_file() else None


def learners_section(report_dir: Path) -> dict | None:
    """The learners experiment's answer and spec (``learners.json``), when it has been run."""
    f = Path(report_dir) / "learners.json"
    if not f.is_file():
        return None
    j = json.loads(f.read_text())
    return {"answer": j["answer"], "spec": j["spec"], "meta": j["meta"]}


def _f(v: float | None, spec: str = ".3g") -> str:
    return "–" if v is None else format(v, spec)


def _yes(b: bool | None) -> str:
    return "–" if b is None else ("yes" if b else "no")


def sensitivity_lines(sens: dict) -> list[str]:
    """What the sensitivity sweep says about the paper's Table 1 (sensitivity.md has every setting)."""
    imp = sens["implication"]
    c, d = imp["closest"], imp["default"]
    def setting(r):
        xd = "∞" if r["x_div"] is None else f"{r['x_div']:.0e}"
        return (f"K0 = {r['K0']}, x_div = {xd}, horizon {r['horizon']}, Q = {r['Q']:g}, γ = {r['gamma']:g}, "
                f"tol = {r['tol']:g}, j_min = {r['j_min']}, m_φ = {r['m_phi']:g}")
    L = ["## Reproduction explained: which unstated choices give the paper's Table 1 (experiment=sensitivity)", ""]
    if d is not None:
        L.append(f"- Our default setting ({setting(d)}) matches {d['matches']}/40 of the paper's AQC and AC cells "
                 f"(edges AQC {d['aqc_edge']:g}, AC {d['ac_edge']:g}); its ✓ cells stay below ‖x‖ = "
                 f"{d['max_stable_peak']:.3g}.")
    verb = "reproduce the paper's AQC and AC rows exactly" if imp["exact"] else \
        f"come closest, {imp['best_matches']}/40 cells"
    L.append(f"- {imp['n_closest']} settings {verb}; the one with the smallest transients is {setting(c)} "
             f"(edges AQC {c['aqc_edge']:g}, AC {c['ac_edge']:g}). It calls rollouts stable whose ‖x‖ reaches "
             f"{c['max_stable_peak']:.3g} before it settles: under such a setting a ✓ at large α2 means the state "
             "comes back within tol by the end of the horizon, whatever the transient in between.")
    for r in sens.get("rl", []):
        L.append(f"- RL, DDPG training seed {r['train_seed']}: {r['rl_row']} (edge {r['rl_edge']:g}), "
                 f"{r['matches']}/{r['of']} cells equal to the paper's RL row.")
    return [*L, ""]


def _sampled(check: dict) -> int:
    """The rollouts a certificate check simulated from the certified sets, every kind and precision."""
    return sum(p["rollouts"] for kind in check["sampled"].values() for p in kind.values())


def certificate_lines(c: dict) -> list[str]:
    """Certificates beside the simulations (Table 1's run with certify=true)."""
    ch, certs = c["check"], c["certificates"]
    tx = ch["test_x0"]
    learned = [e for e in certs if e["controller"] not in ("aqc", "ac")]
    plain = [e for e in learned if not e["quantized"]]
    quant = [e for e in learned if e["quantized"]]
    L = ["## Certificates beside the simulations", "",
         f"Unquantized learner loops (v = u, on A_w(α2), controller on from k = 0): "
         f"{sum(e['certified'] for e in plain)} of {len(plain)} (seed, α2) certified "
         f"({ch['tried']} tried); quantized loops: {sum(e['certified'] for e in quant)} of {len(quant)}.",
         f"Soundness: {_sampled(ch)} rollouts from the states the certified E claim (its boundary, its "
         f"interior and the certified ball about 0; the actor in float32 and in float64), "
         f"{len(ch['contradicted'])} certificates contradicted"
         + (f" ({ch['contradicted']})" if ch["contradicted"] else "") + ".",
         f"Against the test x0 in the same setting ({ch['tried']} tried entries): {tx['inside']} (entry, x0) "
         f"lie inside a certified E, {ch['agree']} of them stable as certified; {tx['outside']} lie outside "
         f"every certified E (nothing claimed), {tx['outside_stable']} of them stable; the certificate is "
         f"conservative (not certified, ✓ from every test x0) in {len(ch['conservative'])} entries"
         + (" (α2 = " + ", ".join(sorted({f"{w['alpha2']:g}" for w in ch["conservative"]})) + ")"
            if ch["conservative"] else "") + ".", ""]
    if quant:
        proven = sum(bool(e["extra"].get("proof")) for e in quant)
        L += [f"Quantized loops: no common quadratic Lyapunov function of the linearized sector loop "
              f"(q(u)/u ∈ [1, M2_max], the (g − 1)Bμ(x*) offset dropped) for {proven} of {len(quant)}, each "
              "proven by an unstable vertex or by two solvers; for the other "
              f"{len(quant) - proven} none was found. A certificate using more of the quantizer's structure "
              "is not implemented.", ""]
    return L


def render(s: dict) -> str:
    """summary.md from :func:`build`'s numbers (every number printed comes from there)."""
    L: list[str] = ["# rl_vs_aqc report: the paper's claims beside our evidence", ""]
    for section in (_header, _switch, _nominal, _table1, _loss, _certificate, _extensions, _values):
        L += section(s)
    return "\n".join(L)


def _header(s: dict) -> list[str]:
    """The command, commit, machine and walls."""
    L: list[str] = []
    meta = s["meta"]
    L += [f"Command: `{meta['command']}`; commit {meta['commit']}; {meta['machine']}; torch {meta['torch']}; "
          f"written {meta['date']}; wall {meta['wall_seconds']:.0f} s "
          f"(DDPG training {meta['train_seconds']:.0f} s, {meta['trained']} seeds trained, "
          f"{meta['cached']} loaded from the cache).", ""]
    return L


def _switch(s: dict) -> list[str]:
    """Claim 1: Fig. 5, every switch time."""
    L: list[str] = []
    sw = s["switch"]
    L += ["## 1. AQC stabilizes every switch time with η ≡ 1; earlier switches give larger transients",
          "", f"Fig. 5 (α2 = {s['loss']['alpha2']:g}). Per t_d: stable rollouts, and over x0 the largest peak "
          "‖x‖ after the switch (max over k ≥ t_d) and over the whole rollout:", "",
          "| controller | " + " | ".join(f"t_d = {t}" for t in next(iter(sw.values()))["by_t_d"]) + " | all |",
          "|---|" + "---|" * (len(next(iter(sw.values()))["by_t_d"]) + 1)]
    for c, v in sw.items():
        L.append(f"| {LABELS[c]} | " + " | ".join(
            f"{d['stable']}/{d['n']}, after {_f(d['max_peak_after_switch'])}, peak {_f(d['max_peak_norm'])}"
            for d in v["by_t_d"].values()) + f" | {v['stable']}/{v['n']} |")
    a = sw.get("aqc")
    if a:
        L += ["", f"Evidence: AQC stable in {a['stable']}/{a['n']} rollouts; its peak after the switch is "
              "non-increasing in t_d: "
              f"{_yes(a['peak_non_increasing_in_t_d'])}.", ""]
    return L


def _nominal(s: dict) -> list[str]:
    """Claim 2: the nominal plant's transients."""
    L: list[str] = []
    nm = s["nominal"]
    L += ["## 2. DDPG has faster transients and better damping on the nominal plant", "",
          "Nominal plant throughout (no switch), η ≡ 1; overshoot = peak ‖x‖ / ‖x0‖:", "",
          "| controller | stable | median settling step | median overshoot | median IAE |", "|---|---|---|---|---|"]
    for c, v in nm.items():
        L.append(f"| {LABELS[c]} | {v['stable']}/{v['n']} | {_f(v['median_settling_step'], '.0f')} | "
                 f"{_f(v['median_overshoot'])} | {_f(v['median_iae'])} |")
    if "aqc" in nm and "ddpg" in nm:
        L += ["", "Per x0 (settling step / overshoot), AQC vs DDPG:", "", "| x0 | AQC | DDPG |", "|---|---|---|"]
        for pa, pd in zip(nm["aqc"]["per_x0"], nm["ddpg"]["per_x0"], strict=True):
            L.append(f"| {pa['x0']} | {_f(pa['settling_step'], '.0f')} / {_f(pa['overshoot'])} | "
                     f"{_f(pd['settling_step'], '.0f')} / {_f(pd['overshoot'])} |")
        ds, as_ = nm["ddpg"]["median_settling_step"], nm["aqc"]["median_settling_step"]
        faster = None if ds is None or as_ is None else ds < as_
        damped = nm["ddpg"]["median_overshoot"] <= nm["aqc"]["median_overshoot"]
        L += ["", f"Evidence: DDPG settles faster: {_yes(faster)}; DDPG overshoots less: {_yes(damped)}.", ""]
    return L


def _table1(s: dict) -> list[str]:
    """Claim 3: Table 1's α2 edges."""
    L: list[str] = []
    t1 = s["table1"]
    L += ["## 3. DDPG stays stable only near its training plant (Table 1: RL ✓ for α2 ≤ 2, AQC up to 18, AC up to 20)",
          "", "| controller | our α2 edge | paper's edge | α2 with ✓ |", "|---|---|---|---|"]
    for c in ("ddpg", "aqc", "ac"):
        if c in t1:
            L.append(f"| {LABELS[c]} | {_f(t1[c]['edge'], 'g')} | {t1[c]['paper_edge']} | "
                     f"{', '.join(f'{x:g}' for x in t1[c]['stable_alpha2']) or 'none'} |")
    L += ["", f"Evidence: the order RL ⊆ AQC ⊆ AC holds: {_yes(t1['order_holds'])}. Edges are the largest α2 "
          "up to which every α2 is ✓ (stable for every t_d, x0 and, for RL, every training seed).", ""]
    if "ddpg" in t1 and "edge_per_seed" in t1["ddpg"]:
        L += ["RL's edge per training seed: " + ", ".join(f"seed {s}: {_f(e, 'g')}"
                                                        for s, e in t1["ddpg"]["edge_per_seed"].items()) + ".", ""]
    L += ["Unstable rollouts with η ≡ 1 over the α2 grid, and how many of them crossed x_div (a transient "
          "peak, not a bounded miss of the tolerance): " + "; ".join(
              f"{LABELS[c]} {t1[c]['unstable_diverged']}/{t1[c]['unstable_rollouts']}"
              for c in ("ddpg", "aqc", "ac") if c in t1) + ".", ""]
    return L


def _loss(s: dict) -> list[str]:
    """Claim 4: P(✓) under packet loss, and Fig. 6."""
    L: list[str] = []
    lo = s["loss"]
    L += ["## 4. Under packet loss AQC is more robust than DDPG", "",
          f"P(✓) at α2 = {lo['alpha2']:g} with its 95 % Wilson interval, and P(✓) averaged over the α2 grid:", "",
          "| p̄ | RL | AQC | AC | RL mean over α2 | AQC mean over α2 | AC mean over α2 |",
          "|---|---|---|---|---|---|---|"]
    for p, row in lo["by_p_bar"].items():
        def ci(c, row=row):
            v = row.get(c)
            return "–" if not v else f"{v['p']:.2f} [{v['low']:.2f}, {v['high']:.2f}] (n = {v['trials']})"
        def mean(c, row=row):
            v = row.get(c)
            return "–" if not v else f"{v['mean_p_over_alpha2']:.2f}"
        L.append(f"| {p} | {ci('ddpg')} | {ci('aqc')} | {ci('ac')} | {mean('ddpg')} | {mean('aqc')} | {mean('ac')} |")
    L += ["", f"Evidence: AQC's P(✓) ≥ DDPG's at every p̄: {_yes(lo['aqc_at_least_ddpg_everywhere'])}.", ""]
    f6 = s["fig6"]
    L += ["Fig. 6 (channel seed 0): " + "; ".join(f"{LABELS[c]} {v['stable']}/{v['n']} stable" for c, v in f6.items())
          + ".", ""]
    return L


def _certificate(s: dict) -> list[str]:
    """Claim 5: the packet-loss certificate."""
    L: list[str] = []
    ce = s["certificate"]
    L += ["## 5. The packet-loss certificate (eq:packet_bound)", "",
          f"Largest guaranteed p̄ = {ce['max_guaranteed_p_bar']:.4f} (σ̄_A = {ce['sigma_A']:.4f}, Fig. 6's plant); "
          "tested "
          + ", ".join(f"p̄ = {p} ({'certified' if ok else 'not certified'})" for p, ok in ce["certified"].items())
          + ". AQC's stability at the uncertified levels is measured, not guaranteed.", ""]
    return L


def _extensions(s: dict) -> list[str]:
    """Beyond the paper: the sensitivity sweep, the certificates, the learners."""
    L: list[str] = []
    if s.get("sensitivity"):
        L += sensitivity_lines(s["sensitivity"])
    if s.get("certificates"):
        L += certificate_lines(s["certificates"])
    if s.get("learners"):
        from rl_vs_aqc.report.learners import LearnersSpec, render_answer

        sp = {k: tuple(v) if isinstance(v, list) else v for k, v in s["learners"]["spec"].items()}
        L += render_answer(s["learners"]["answer"], LearnersSpec(**sp))
        L += [f"(learners.md: `{s['learners']['meta'].get('command', '')}`, training seeds "
              f"{s['learners']['meta'].get('train_seeds')}.)", ""]
    return L


def _values(s: dict) -> list[str]:
    """The values used: the design, the policies, each experiment's resolved config."""
    L: list[str] = []
    def mat(M):
        return "[" + "; ".join(" ".join(f"{v:.4g}" for v in row) for row in M) + "]"
    L += ["## Values used", "",
          f"AQC design (nominal plant): K_g = {mat(s['design']['K_g'])}, ε = {s['design']['eps']:.4g}, "
          f"P = {mat(s['design']['P'])}.", ""]
    if s["policies"]:
        L += ["DDPG policies (Table 1):", "", "| training seed | policy | frames | training s | best worst-x0 tail |",
              "|---|---|---|---|---|"]
        for pol in s["policies"]:
            L.append(f"| {pol['train_seed']} | `{pol['policy']}` | {pol['frames']} | {pol['train_seconds']:.0f} | "
                     f"{_f(pol['best_eval'].get('worst_tail'), '.3g')} |")
        L.append("")
    for name, cfg in s["configs"].items():
        L += [f"<details><summary>experiment={name}: resolved config</summary>", "", "```json",
              json.dumps(cfg, indent=1), "```", "", "</details>", ""]
    return L
