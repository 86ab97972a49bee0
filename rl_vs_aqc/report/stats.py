"""P(stable) over Monte Carlo trials with Wilson intervals, Table 1's ✓/✗ cells, and the two
statistics the learners table's bootstraps call thousands of times (the IQM, the median of
resampled seeds' pooled values), exact and cheap.

A *trial* is one channel realisation (channel seed) for one DDPG training seed (AQC and AC have
one "training seed"); it succeeds when the controller is stable for every t_d and every x0 of
the grid, the criterion of the paper's Table 1 ✓.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass

import numpy as np
from scipy.stats import binomtest


def wilson_interval(successes: int, trials: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion (``scipy.stats.binomtest``)."""
    ci = binomtest(successes, trials).proportion_ci(confidence_level=confidence, method="wilson")
    return float(ci.low), float(ci.high)


@dataclass(frozen=True)
class Cell:
    """One controller at one (α2, p̄): trials (seed pairs), successes (stable for every t_d and x0),
    the stable fraction of all its rollouts, and the Wilson interval of successes / trials."""

    controller: str
    alpha2: float | None
    p_bar: float
    trials: int
    successes: int
    rollouts: int
    stable_rollouts: int
    low: float
    high: float

    @property
    def p(self) -> float:
        return self.successes / self.trials

    @property
    def rollout_fraction(self) -> float:
        return self.stable_rollouts / self.rollouts

    @property
    def check(self) -> bool:
        """The paper's ✓: every trial stable for every t_d and x0."""
        return self.successes == self.trials


def trials(records: list[dict]) -> dict[tuple, bool]:
    """Each trial's outcome, keyed (controller, α2, p̄, train seed, channel seed): stable for every
    t_d and x0 of the grid."""
    ok: dict[tuple, bool] = {}
    for r in records:
        t = (r["controller"], r["alpha2"], r["p_bar"], r.get("train_seed"), r["channel_seed"])
        ok[t] = ok.get(t, True) and bool(r["stable"])
    return ok


def cells(records: list[dict], confidence: float = 0.95) -> dict[tuple[str, float | None, float], Cell]:
    """Every (controller, α2, p̄) of ``records`` as a :class:`Cell`."""
    counts: dict[tuple, list[int]] = defaultdict(lambda: [0, 0])
    for r in records:
        c = counts[(r["controller"], r["alpha2"], r["p_bar"])]
        c[0] += 1
        c[1] += bool(r["stable"])
    per_key: dict[tuple, list[int]] = defaultdict(lambda: [0, 0])
    for t, ok in trials(records).items():
        pk = per_key[t[:3]]
        pk[0] += 1
        pk[1] += ok
    out = {}
    for key, (n, k) in per_key.items():
        lo, hi = wilson_interval(k, n, confidence)
        out[key] = Cell(*key, trials=n, successes=k, rollouts=counts[key][0], stable_rollouts=counts[key][1],
                        low=lo, high=hi)
    return out


def edge(checks: dict[float, bool]) -> float | None:
    """The α2 edge: the largest α2 up to which every α2 of the grid is ✓ (None if the first is ✗)."""
    last = None
    for a in sorted(checks):
        if not checks[a]:
            break
        last = a
    return last


def iqm(scores: np.ndarray) -> float:
    """The interquartile mean of every (finite) score: rliable's ``metrics.aggregate_iqm``, computed
    as it is (scipy's ``trim_mean(·, 0.25)``: the same partition, the same mean) without scipy's
    per-call argument handling, which cost 20 s of a learners report's 2,000-replicate bootstraps."""
    a = np.ravel(np.asarray(scores, dtype=float))
    low = int(0.25 * a.size)
    return float(np.mean(np.partition(a, (low, a.size - low - 1))[low:a.size - low]))


class PooledMedian:
    """``median(concatenate([groups[i] for i in idx]))`` of finite values for each row of ``idx``
    (group indices, a bootstrap's resamples: scipy's ``vectorized`` statistic), without concatenating: the pooled
    values sorted once, each resample's median found by bisection on its count of values ≤ v (each
    group's count weighted by how often the resample drew it); the same number as ``np.median``'s
    (the middle value, or the mean of the two middle ones)."""

    def __init__(self, groups: list[np.ndarray]):
        sizes = np.array([len(g) for g in groups])
        pooled = np.concatenate(groups)
        order = np.argsort(pooled, kind="stable")
        self.values = pooled[order]
        label = np.repeat(np.arange(len(groups)), sizes)[order]
        self.below = np.cumsum(np.eye(len(groups), dtype=np.int64)[label], axis=0)  # (P, G): per group, ≤ position
        self.sizes = sizes

    def __call__(self, idx: np.ndarray, axis: int = -1) -> np.ndarray:
        idx = np.moveaxis(np.asarray(idx, dtype=np.int64), axis, -1)
        flat = idx.reshape(-1, idx.shape[-1])
        counts = (flat[:, :, None] == np.arange(len(self.sizes))).sum(axis=1)  # (R, G): draws of each group
        total = counts @ self.sizes
        low, high = self.kth(counts, (total - 1) // 2), self.kth(counts, total // 2)
        return np.where(total % 2 == 1, high, (low + high) / 2).reshape(idx.shape[:-1])

    def kth(self, counts: np.ndarray, k: np.ndarray) -> np.ndarray:
        """Per resample, its k-th smallest value (0-based): the first position whose weighted count
        of values at or before it exceeds k."""
        lo, hi = np.zeros(len(k), dtype=np.int64), np.full(len(k), len(self.values) - 1)
        while np.any(open_ := lo < hi):
            mid = (lo + hi) // 2
            past = np.einsum("rg,rg->r", self.below[mid], counts) > k
            hi, lo = np.where(open_ & past, mid, hi), np.where(open_ & ~past, mid + 1, lo)
        return self.values[lo]
