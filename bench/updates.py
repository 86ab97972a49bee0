"""Updates/s of each learner's one update (``Update``, stacked plain tensors) against TorchRL's own
loss run per member (``DDPGLoss``/``TD3Loss``/``SACLoss``, torch's Adam, ``SoftUpdate``, as the sota
implementations run it: the oracle of ``tests/test_stacked_update.py``) and, for DDPG, against that
loss vmapped over the members' stacked parameters (``TensorDict.from_modules`` + ``torch.vmap`` of
``torch.func.grad``), at S = 1 and S = 10 members, batch 256 (the quick preset's), one thread; and
the stacked update with ``train.compile`` (its losses and Adam steps under ``torch.compile``,
inductor) against itself eager: how much it gives, its warm-up, and how far its float rounding
moves the weights; and the stacked update on two torch threads against one (``train.threads``), with
whether its weights are the same bits.

    python bench/updates.py            # every row; run.py prints them too
    python bench/updates.py compiled   # the torch.compile rows only
    python bench/updates.py threads    # the two-thread rows only
    python bench/updates.py recurrent  # SAC's recurrent form (algo.recurrent=25) against SAC's
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from helpers import stacked_batch, transition_batch  # noqa: E402
from tensordict import TensorDict  # noqa: E402
from test_stacked_update import Oracle, Stream  # noqa: E402

from rl_vs_aqc.config.compose import compose_config  # noqa: E402
from rl_vs_aqc.envs.build import make_train_env, nominal_design  # noqa: E402
from rl_vs_aqc.training.loop import learner  # noqa: E402


def _agents(overrides: list[str], S: int):
    """The config of ``overrides``, its learner's module and S members built from seeds 0 … S − 1."""
    cfg, _ = compose_config(overrides)
    env, mod = make_train_env(cfg, nominal_design(cfg)), learner(cfg)
    agents = []
    for s in range(S):
        torch.manual_seed(s)
        agents.append(mod.build(cfg, env))
    return cfg, mod, agents


def _setup(algo: str, S: int, batch: int = 256, compiled: bool = False):
    cfg, mod, agents = _agents([f"algo={algo}", f"train.batch_size={batch}",
                                f"train.compile={str(compiled).lower()}"], S)
    g = torch.Generator().manual_seed(1)
    tds = [[transition_batch(g, batch) for _ in range(S)] for _ in range(20)]
    return cfg, mod, agents, tds


def _stacked(algo: str, S: int, compiled: bool = False):
    """A fresh stacked update of S members, their streams and 20 stacked batches."""
    cfg, mod, agents, tds = _setup(algo, S, compiled=compiled)
    return mod.Update(agents, cfg), [Stream(s) for s in range(S)], [stacked_batch(b) for b in tds]


def _weights(upd) -> torch.Tensor:
    """Every stacked tensor of an update, flat."""
    return torch.cat([t.reshape(-1) for t in upd.state_dict().values()])


def stacked_per_s(algo: str, S: int, n: int = 300) -> float:
    """Member-updates/s of the stacked update."""
    upd, streams, batches = _stacked(algo, S)
    for i in range(20):
        upd.update(batches[i % 20], i, streams)
    t0 = time.perf_counter()
    for i in range(n):
        upd.update(batches[i % 20], i, streams)
    return n * S / (time.perf_counter() - t0)


def oracle_per_s(algo: str, S: int, n: int = 100) -> float:
    """Member-updates/s of TorchRL's loss, one member after another."""
    cfg, _, agents, tds = _setup(algo, S)
    oracles = [Oracle(algo, a, cfg) for a in agents]
    for i in range(10):
        for s, o in enumerate(oracles):
            o.step(tds[i % 20][s], i)
    t0 = time.perf_counter()
    for i in range(n):
        for s, o in enumerate(oracles):
            o.step(tds[i % 20][s], i)
    return n * S / (time.perf_counter() - t0)


def vmapped_ddpg_per_s(S: int, n: int = 100) -> float:
    """Member-updates/s of ``DDPGLoss`` vmapped over the members' stacked parameters: one
    ``torch.vmap(torch.func.grad(loss))`` call, then Adam (foreach) and the soft update on the stacked
    tensors (the lerp of the targets)."""
    cfg, _, agents, tds = _setup("ddpg", S)
    loss = agents[0].loss
    params = TensorDict.from_modules(*[a.loss for a in agents]).data.to_tensordict()  # (S, ...) plain leaves
    online = [k for k in params.keys(True, True) if "target_" not in "".join(k if isinstance(k, tuple) else (k,))]
    target = {k: params.get(k) for k in params.keys(True, True) if k not in online}

    def objective(p: dict, td: TensorDict) -> torch.Tensor:  # a dict of tensors: torch.func's pytree
        with TensorDict(p).unflatten_keys(".").to_module(loss):
            out = loss(td)
        return out["loss_actor"] + out["loss_value"]

    flat_grad = torch.vmap(torch.func.grad(objective), (0, 0))

    def grad(p: TensorDict, td: TensorDict) -> TensorDict:
        return TensorDict(flat_grad(dict(p.flatten_keys(".").items()), td)).unflatten_keys(".")

    leaves = [params.get(k) for k in online]
    lr = {"actor_network_params": cfg.train.lr_actor, "value_network_params": cfg.train.lr_critic}
    opt = torch.optim.Adam([{"params": [params.get(k) for k in online if k[0] == name], "lr": r}
                            for name, r in lr.items()], foreach=True)
    batches = [torch.stack(b) for b in tds]

    def step(i: int) -> None:
        g = grad(params, batches[i % 20])
        for k, leaf in zip(online, leaves, strict=True):
            leaf.grad = g.get(k)
        opt.step()
        with torch.no_grad():
            for k, t in target.items():
                name = k[0].replace("target_", "")
                src = params.get((name, *k[1:]))
                t.lerp_(src, cfg.train.tau)

    for i in range(5):
        step(i)
    # the same computation as the stacked update: every weight agrees after those 5 updates
    _, mod, fresh, _ = _setup("ddpg", S)
    upd, streams = mod.Update(fresh, cfg), [Stream(s) for s in range(S)]
    for i in range(5):
        upd.update(stacked_batch(tds[i % 20]), i, streams)
    ref = TensorDict.from_modules(*[a.loss for a in fresh]).data
    for k in params.keys(True, True):
        torch.testing.assert_close(params.get(k), ref.get(k), atol=1e-5, rtol=0, msg=str(k))
    t0 = time.perf_counter()
    for i in range(n):
        step(i)
    return n * S / (time.perf_counter() - t0)


def _why(e: Exception) -> str:
    """An exception's own error line (inductor's wraps it: ``backend='inductor' raised:`` first;
    another's is its type and first line)."""
    lines = str(e).splitlines()
    own = f"{type(e).__name__}: {lines[0] if lines else ''}"
    return next((ln for ln in lines[1:] if "Error" in ln.split(":")[0]), own)[:110]


def compiled_row(algo: str, S: int, n: int = 300) -> tuple[str, str, str, str]:
    """The stacked update with ``train.compile`` against itself eager: its member-updates/s, the
    compile's warm-up (20 updates: each loss and each optimizer's step compiled once), and the
    largest weight difference after those 20 updates."""
    runs = {}
    for compiled in (False, True):
        upd, streams, batches = _stacked(algo, S, compiled)
        t0 = time.perf_counter()
        try:
            for i in range(20):
                upd.update(batches[i], i, streams)
        except Exception as e:  # noqa: BLE001 - the row says why the compiled form did not run
            return (f"{algo.upper()} update, S={S}, batch 256", f"stacked {runs[False][0]:,.0f} member-updates/s",
                    f"train.compile: fails ({_why(e)})", "n/a")
        warm = time.perf_counter() - t0
        weights = _weights(upd)
        t0 = time.perf_counter()
        for i in range(n):
            upd.update(batches[i % 20], 20 + i, streams)
        runs[compiled] = (n * S / (time.perf_counter() - t0), warm, weights)
    (eager, _, w0), (comp, warm, w1) = runs[False], runs[True]
    return (f"{algo.upper()} update, S={S}, batch 256", f"train.compile {comp:,.0f} member-updates/s "
            f"(warm-up {warm:.0f} s; weights after 20 updates within {float((w1 - w0).abs().max()):.0e})",
            f"stacked eager {eager:,.0f}/s", f"{comp / eager:.2f}×")


def compiled_rows() -> list[tuple[str, str, str, str]]:
    return [compiled_row(algo, S) for algo in ("ddpg", "td3", "sac") for S in (1, 10)]


def threads_row(algo: str, S: int, n: int = 200, reps: int = 3) -> tuple[str, str, str, str]:
    """The stacked update on two torch threads against one, the two alternated ``reps`` times (best of
    each), and whether two identical copies updated 20 + ``n`` times on one and on two threads end with
    the same bits (a thread count that changed the rounding would need its own cache key)."""
    rates: dict[int, list[float]] = {1: [], 2: []}
    weights = {}
    for _ in range(reps):
        for nt in (1, 2):
            upd, streams, batches = _stacked(algo, S)
            torch.set_num_threads(nt)
            for i in range(20):  # the first calls' allocations out of the timing
                upd.update(batches[i], i, streams)
            t0 = time.perf_counter()
            for i in range(n):
                upd.update(batches[i % 20], 20 + i, streams)
            rates[nt].append(n * S / (time.perf_counter() - t0))
            weights[nt] = _weights(upd)
    torch.set_num_threads(1)
    same = "the same bits" if torch.equal(weights[1], weights[2]) else "other rounding"
    one, two = max(rates[1]), max(rates[2])
    what = f"2 threads {two:,.0f} member-updates/s ({same} after {20 + n})"
    return f"{algo.upper()} update, S={S}, batch 256", what, f"1 thread {one:,.0f}/s", f"{two / one:.2f}×"


def threads_rows() -> list[tuple[str, str, str, str]]:
    return [threads_row(algo, S) for algo in ("ddpg", "td3", "sac") for S in (1, 10)]


def recurrent_per_s(S: int, n: int = 100, oracle: bool = False) -> float:
    """Member-updates/s of SAC's recurrent form (25 units, sequences of 16 with 4 of burn-in: 22 a
    member, 264 loss steps), stacked, or (``oracle``) by TorchRL's modules one member at a time."""
    from test_recurrent import RecurrentOracle, _sequences

    cfg, mod, agents = _agents(["algo=sac", "algo.recurrent=25", "train.mirror=false"], S)
    g = torch.Generator().manual_seed(1)
    seqs = [[_sequences(g, B=22, L=16, d=4, H=25, b=4) for _ in range(S)] for _ in range(10)]
    if oracle:
        oracles = [RecurrentOracle(a, cfg) for a in agents]
        def step(i):
            for o, seq in zip(oracles, seqs[i % 10], strict=True):
                o.step({k: v.clone() for k, v in seq.items()})
    else:
        upd, streams = mod.Update(agents, cfg), [Stream(s) for s in range(S)]
        batches = [{k: torch.stack([b[k] for b in per]) for k in per[0]} for per in seqs]
        def step(i):
            upd.update(batches[i % 10], i, streams)
    for i in range(5):
        step(i)
    t0 = time.perf_counter()
    for i in range(n):
        step(i)
    return n * S / (time.perf_counter() - t0)


def recurrent_rows(reps: int = 3) -> list[tuple[str, str, str, str]]:
    """The recurrent update against the memoryless SAC's (batch 256) and against its oracle."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    rows = []
    for S in (1, 10):
        ours = statistics.median(recurrent_per_s(S) for _ in range(reps))
        plain = statistics.median(stacked_per_s("sac", S) for _ in range(reps))
        stock = statistics.median(recurrent_per_s(S, n=30, oracle=True) for _ in range(reps))
        rows.append((f"SAC recurrent update (25 units, 22 × 16 steps), S={S}", f"stacked {ours:,.0f} member-updates/s",
                     f"SAC stacked {plain:,.0f}/s; TorchRL modules per member {stock:,.0f}/s",
                     f"{ours / plain:.2f}× SAC's, {ours / stock:.2f}× the modules'"))
    torch.set_num_threads(threads)
    return rows


def update_rows(reps: int = 3) -> list[tuple[str, str, str, str]]:
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the trainings are single-threaded (train.threads = 1)
    rows = []
    for algo in ("ddpg", "td3", "sac"):
        for S in (1, 10):
            ours = statistics.median(stacked_per_s(algo, S) for _ in range(reps))
            stock = statistics.median(oracle_per_s(algo, S) for _ in range(reps))
            rows.append((f"{algo.upper()} update, S={S}, batch 256", f"stacked {ours:,.0f} member-updates/s",
                         f"TorchRL loss per member {stock:,.0f}/s", f"{ours / stock:.2f}×"))
    for S in (1, 10):
        ours = statistics.median(stacked_per_s("ddpg", S) for _ in range(reps))
        try:
            vm = statistics.median(vmapped_ddpg_per_s(S) for _ in range(reps))
            rows.append((f"DDPG update, S={S}, batch 256", f"stacked {ours:,.0f} member-updates/s",
                         f"DDPGLoss vmapped {vm:,.0f}/s", f"{ours / vm:.2f}×"))
        except Exception as e:  # noqa: BLE001 - the row says why the vmapped form did not run
            rows.append((f"DDPG update, S={S}, batch 256", f"stacked {ours:,.0f} member-updates/s",
                         f"DDPGLoss vmapped: fails ({_why(e)})", "n/a"))
    rows += compiled_rows() + threads_rows() + recurrent_rows()
    torch.set_num_threads(threads)
    return rows


if __name__ == "__main__":
    from run import _print  # noqa: E402

    if sys.argv[1:] == ["compiled"]:
        torch.set_num_threads(1)
        _print(compiled_rows())
    elif sys.argv[1:] == ["threads"]:
        _print(threads_rows())
    elif sys.argv[1:] == ["recurrent"]:
        _print(recurrent_rows())
    else:
        _print(update_rows())
