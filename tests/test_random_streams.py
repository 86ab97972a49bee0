import torch

from rl_vs_aqc.random_streams import reference_uniform, stream_keys, uniform


def test_matches_pure_python_reference():
    keys = stream_keys(7, torch.arange(50))
    for c in (0, 1, 2, 999, 2**40):
        u = uniform(keys, torch.tensor(c))
        for i in (0, 13, 49):
            assert float(u[i]) == reference_uniform(int(keys[i]), c)


def test_uniform_statistics_and_independence_of_batch():
    keys = stream_keys(0, torch.arange(4000)).unsqueeze(-1)
    u = uniform(keys, torch.arange(50))
    assert 0 <= float(u.min()) and float(u.max()) < 1
    assert abs(float(u.mean()) - 0.5) < 0.005
    assert abs(float(u.var()) - 1 / 12) < 0.002
    # a stream does not depend on its neighbours, and seeds differ
    torch.testing.assert_close(uniform(keys[17:18], torch.arange(50)), u[17:18])
    assert not torch.equal(uniform(stream_keys(1, torch.arange(4000)).unsqueeze(-1), torch.arange(50)), u)


_MASK = (1 << 64) - 1
_G, _C1, _C2 = 0x9E3779B97F4A7C15, 0xBF58476D1CE4E5B9, 0x94D049BB133111EB


def _mix(z: int) -> int:
    z &= _MASK
    z = ((z ^ (z >> 30)) * _C1) & _MASK
    z = ((z ^ (z >> 27)) * _C2) & _MASK
    return z ^ (z >> 31)


def _as_int64(z: int) -> int:
    return z - (1 << 64) if z >> 63 else z


def test_stream_keys_match_pure_python():
    """key = H(H(index + seed·φ) + φ) mod 2⁶⁴, written with Python's unbounded ints; any integer
    dtype of the index gives the same keys."""
    for seed in (0, 7, 2**40 + 3):
        want = [_as_int64(_mix(_mix(i + seed * _G) + _G)) for i in range(6)]
        assert stream_keys(seed, torch.arange(6)).tolist() == want
        assert stream_keys(seed, torch.arange(6, dtype=torch.int32)).tolist() == want
    # an int32 counter is read as int64, not multiplied in its own width
    key = int(stream_keys(3, torch.tensor([5])))
    counter = torch.tensor([2**30], dtype=torch.int32)
    assert float(uniform(torch.tensor([key]), counter)) == reference_uniform(key, 2**30)


def test_signed_is_twos_complement():
    from rl_vs_aqc.random_streams import _signed

    assert _signed(0) == 0 and _signed(2**63 - 1) == 2**63 - 1
    assert _signed(2**63) == -(2**63) and _signed(2**64 - 1) == -1 and _signed(_G) == _G - 2**64
