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
