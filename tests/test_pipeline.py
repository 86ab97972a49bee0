"""pipeline.run_all: runs evaluated in worker processes write what they write one at a time, and
their console output comes back whole and in the order of the runs."""

from helpers import compose_cfg

from rl_vs_aqc.file_formats import read_records
from rl_vs_aqc.pipeline import run_all


def test_runs_in_workers_write_the_records_of_one_at_a_time_and_print_in_order(tmp_path, capsys):
    grid = ["p_bar=[0,0.3]", "eval.n_seeds=3", "t_d=[10,20]"]
    slow, _ = compose_cfg(tmp_path, "scenario=aqc_loss", "alpha2=[1,2,5,9]", "eval.horizon=300", *grid)
    fast, _ = compose_cfg(tmp_path, "scenario=ac_loss", "alpha2=[2]", "eval.horizon=40", *grid)
    frames = {}
    for jobs in (1, 2):
        # the first run is the longer: output printed as each finishes would come second
        run_all([(slow, tmp_path / f"j{jobs}" / "slow", None), (fast, tmp_path / f"j{jobs}" / "fast", None)], jobs)
        text = capsys.readouterr().out
        assert text.index(f"scenario {slow.scenario}:") < text.index(f"scenario {fast.scenario}:"), text
        assert text.count("rollouts, horizon") == 2
        frames[jobs] = {n: read_records(tmp_path / f"j{jobs}" / n, as_frame=True) for n in ("slow", "fast")}
    for name in ("slow", "fast"):
        one, two = frames[1][name], frames[2][name]
        assert len(one) > 0 and one.equals(two), name
    assert set(frames[2]["slow"]["alpha2"]) == {1.0, 2.0, 5.0, 9.0} and set(frames[2]["fast"]["alpha2"]) == {2.0}
