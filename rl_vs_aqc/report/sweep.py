"""A run's summary as one row of a sweep: the aggregate's runs table (:func:`rl_vs_aqc.read_sweep`)
and TensorBoard's HParams metrics (every run logs it, so a multirun compares side by side)."""

from __future__ import annotations

from rl_vs_aqc.report.stats import cells, edge
from rl_vs_aqc.run.records import summarize


def run_summary(records: list[dict], summary: dict[str, dict] | None = None) -> dict:
    """A run's summary per controller c: ``c/P_check`` (trials stable for every t_d and x0 over all
    trials of its (α2, p̄) cells), ``c/edge`` (Table 1's α2 edge), ``c/stable_fraction``,
    ``c/median_iae``; with several p̄ the first two per p̄ (``c/P_check@p_bar=0.3``). ``summary``:
    :func:`~rl_vs_aqc.run.records.summarize` of the records, when the caller has it already."""
    row: dict = {}
    by_cell = cells(records)
    for c, s in (summarize(records) if summary is None else summary).items():
        mine = {key: cell for key, cell in by_cell.items() if key[0] == c}
        p_bars = sorted({key[2] for key in mine})
        for p in p_bars:
            at = [cell for key, cell in mine.items() if key[2] == p]
            tag = "" if len(p_bars) == 1 else f"@p_bar={p:g}"
            row[f"{c}/P_check{tag}"] = sum(x.successes for x in at) / sum(x.trials for x in at)
            checks = {x.alpha2: x.check for x in at if x.alpha2 is not None}
            row[f"{c}/edge{tag}"] = edge(checks) if checks else None
        row[f"{c}/stable_fraction"] = s["stable_fraction"]
        row[f"{c}/median_iae"] = s["median_iae"]
    return row
