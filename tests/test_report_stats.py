"""The report's bootstrap statistics against the library computations they stand in for: the IQM
against rliable's ``aggregate_iqm``, the pooled median of resampled seeds against concatenating the
seeds' values and taking numpy's median."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from rliable import metrics

from rl_vs_aqc.report.stats import PooledMedian, iqm

finite = st.floats(-1e6, 1e6, allow_nan=False, allow_subnormal=False)


@settings(max_examples=200, deadline=None)
@given(arrays(np.float64, st.integers(1, 40), elements=finite))
def test_iqm_is_rliables_interquartile_mean(a):
    """The same number, bit for bit (a sorted slice of the wrong width, or a mean over the full
    partition, fails on most draws)."""
    assert iqm(a) == metrics.aggregate_iqm(a.reshape(-1, 1))


def test_iqm_by_hand():
    # 8 values: the 2 lowest and 2 highest dropped, the mean of 3, 4, 5, 100 is 28
    assert iqm(np.array([100.0, 1.0, 2.0, 3.0, 4.0, 5.0, 200.0, 300.0])) == 28.0


@settings(max_examples=200, deadline=None)
@given(st.data())
def test_pooled_median_is_the_median_of_the_resampled_seeds_concatenated(data):
    """Groups with ties (values on a half-integer lattice), of unequal sizes; resamples that draw a
    group several times or not at all. Exact equality: a weighting by group size instead of draws,
    or the upper middle value alone on an even count, fails."""
    G = data.draw(st.integers(1, 5))
    groups = [data.draw(arrays(np.float64, st.integers(1, 8), elements=st.integers(0, 8).map(lambda v: v / 2)))
              for _ in range(G)]
    idx = data.draw(arrays(np.int64, st.tuples(st.integers(1, 6), st.just(G)), elements=st.integers(0, G - 1)))
    want = [np.median(np.concatenate([groups[i] for i in row])) for row in idx]
    got = PooledMedian(groups)(idx)
    assert got.shape == (len(idx),) and got.tolist() == want


def test_pooled_median_by_hand_and_along_an_axis():
    groups = [np.array([1.0, 2.0]), np.array([10.0])]
    pm = PooledMedian(groups)
    # [0, 0]: 1, 2, 1, 2 → 1.5; [0, 1]: 1, 2, 10 → 2; [1, 1]: 10, 10 → 10
    assert pm(np.array([[0, 0], [0, 1], [1, 1]])).tolist() == [1.5, 2.0, 10.0]
    assert pm(np.array([[0, 0, 1], [0, 1, 1]]), axis=0).tolist() == [1.5, 2.0, 10.0]
    assert float(pm(np.array([0, 1]))) == 2.0
