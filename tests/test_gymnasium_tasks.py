"""The Gymnasium envs: each passes Gymnasium's checker, and each task's steps, rewards and flags
equal an independent numpy implementation of the plant (eq:plant), the quantizer
(eq:log_quantizer), Alg. 2's trajectory rule and the reward (eq:reward), written here from SPEC's
numbers (A = [[0, 1], [−α, −β]], B = [0, b]ᵀ, P = diag(1, 2), levels 1 + â μ^j) rather than from
the env it wraps, step by step, with loss and a switch."""

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from helpers import ROOT

import rl_vs_aqc
import rl_vs_aqc.gymnasium_tasks  # noqa: F401  (registers the envs)
from rl_vs_aqc.api import compose_config


class NumpyPlant:
    """The paper's plant behind the quantizer with Alg. 2's trajectory rule, in numpy (SPEC §1–§4)."""

    def __init__(self, alpha=1.5, beta=-0.5, b=0.4, gamma=0.5, a_hat=3.0, mu=1.3, m_phi=10.0, j_min=-30):
        self.alpha, self.beta, self.b, self.gamma = alpha, beta, b, gamma
        self.P = np.diag([1.0, 2.0])  # the paper's Riccati design for every α, β (SPEC §3)
        j_max = max(j for j in range(-60, 60) if 1 + a_hat * mu ** j < m_phi)
        self.m2 = [1 + a_hat * mu ** j for j in range(j_max, j_min - 1, -1)]  # coarsest first

    def A(self, alpha):
        return np.array([[0.0, 1.0], [-alpha, -self.beta]])

    def level(self, u, x):
        """Alg. 2: the coarsest M2 with 2(δu)ᵀBᵀPB(δu) ≤ (1 − γ)xᵀx, δ = (M2 − 1)/(M2 + 1); the finest if none."""
        BPB = self.b * self.P[1, 1] * self.b
        for m2 in self.m2:
            d = (m2 - 1) / (m2 + 1)
            if 2 * (d * u) ** 2 * BPB <= (1 - self.gamma) * float(x @ x):
                return m2
        return self.m2[-1]

    @staticmethod
    def quantize(u, m2):
        """q(u) = sign(u) ρ^l with ρ^{l+1} < |u| ≤ ρ^l, ρ = 1/M2."""
        if u == 0:
            return 0.0
        rho = 1.0 / m2
        l = math.floor(math.log(abs(u)) / math.log(rho))
        while rho ** l < abs(u):
            l -= 1
        while rho ** (l + 1) >= abs(u):
            l += 1
        return math.copysign(rho ** l, u)

    def step(self, x, u, eta=True, alpha=None):
        """x(k+1) = A x + η B q(u), and v = q(u)."""
        v = self.quantize(u, self.level(u, x))
        return self.A(self.alpha if alpha is None else alpha) @ x + self.b * np.array([0.0, 1.0]) * v * eta, v

    @staticmethod
    def reward(x_next, T_h, psi=0.1):
        n = float(np.linalg.norm(x_next))
        return -100.0 if n > T_h else 1.0 / (n + psi)


@pytest.mark.parametrize("name", sorted(rl_vs_aqc.gymnasium_tasks.TASKS))
def test_each_task_passes_the_checker(name):
    env = gym.make(f"rl_vs_aqc/{name}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # its advice on unbounded observation boxes
        check_env(env.unwrapped)
    obs, _ = env.reset(seed=0)
    train = name == "QuantizedPlant-v0"
    assert obs.dtype == (np.float32 if train else np.float64) and obs.shape == (2,)
    tasks = rl_vs_aqc.gymnasium_tasks
    assert isinstance(env.unwrapped, tasks.TrainingTask if train else tasks.EvaluationTask)


def _run(env, policy, plant, T_h, episode_len=None, x_div=math.inf, k_on=0, info=None, steps=400):
    """Step ``env`` with ``policy`` and check each step against ``plant`` from the env's own state."""
    x = env.unwrapped._td["observation"][0].double().numpy()
    rtol = 1e-5 if env.unwrapped.dtype.itemsize == 4 else 1e-12
    flags, etas = [], []
    for k in range(steps):
        u = float(policy(x, k))
        obs, r, term, trunc, inf = env.step([u])
        t_d = (info or {}).get("t_d")
        switched = t_d is not None and k >= t_d
        want, v = plant.step(x, u if k >= k_on else 0.0, inf["eta"], info["alpha2"] if switched else None)
        n = float(np.linalg.norm(obs.astype(np.float64)))  # reward and flags: of the state reached
        # float32 rounding is relative to the terms summed (‖A‖ ≤ 4 here), not to their difference
        np.testing.assert_allclose(obs, want, rtol=0, atol=rtol * (1e-3 + 4 * np.abs(x).sum() + abs(v)),
                                   err_msg=f"step {k}")
        assert inf["v"] == pytest.approx(v, rel=rtol, abs=1e-12) and inf["applied"] == pytest.approx(
            v * inf["eta"], rel=rtol, abs=1e-12)
        assert r == pytest.approx(plant.reward(obs.astype(np.float64), T_h), rel=rtol), k
        assert term == (n > T_h if x_div == math.inf else n >= x_div), k
        assert trunc == (not term and episode_len is not None and k + 1 == episode_len), k
        flags.append((term, trunc))
        etas.append(inf["eta"])
        x = obs.astype(np.float64)
        if term or trunc:
            return k + 1, flags, etas
    return steps, flags, etas


def stabilizing(x, k):
    return 3.75 * x[0] - 1.25 * x[1]  # K_g x: deadbeat on the nominal plant


def test_the_training_task_is_the_training_env():
    """train.T_h sets the reward's threshold and ends the episode there; the first action acts (the
    controller is on from k = 0); x0 comes from the training box; episodes are truncated at
    train.episode_len; a stabilizing policy collects the reward 1/(‖x‖ + ψ) to the end."""
    plant = NumpyPlant()
    env = gym.make("rl_vs_aqc/QuantizedPlant-v0", episode_len=50, overrides=["train.T_h=5"])
    obs, info = env.reset(seed=3)
    assert np.all(np.abs(obs) <= 2.0) and info == {"alpha2": 1.5, "t_d": None, "p_bar": 0.0}
    n, flags, _ = _run(env, stabilizing, plant, T_h=5.0, episode_len=50, info=info)
    assert n == 50 and flags[-1] == (False, True)  # truncated at episode_len, never terminated
    # a destabilizing command: terminated once ‖x(k+1)‖ > train.T_h = 5, with reward −100
    env.reset(seed=4, options={"x0": [1.0, -1.0]})
    n, flags, _ = _run(env, lambda x, k: 30.0, plant, T_h=5.0, episode_len=50, info=info)
    assert flags[-1] == (True, False) and n < 50
    # the first action acts: from x0 = 0 a command moves the state at once
    env.reset(seed=5, options={"x0": [0.0, 0.0]})
    obs, *_ = env.step([2.0])
    assert obs[1] == pytest.approx(0.4 * plant.quantize(2.0, plant.level(2.0, np.zeros(2))), rel=1e-4) and obs[1] > 0
    # the default T_h is train.T_h = 20, and x0 is drawn from the box train.x0_low..x0_high
    boxed = gym.make("rl_vs_aqc/QuantizedPlant-v0", overrides=["train.x0_low=-0.5", "train.x0_high=0.25"])
    assert boxed.unwrapped.cfg.train.T_h == 20.0 and boxed.unwrapped.cfg.train.episode_len == 200
    starts = np.array([boxed.reset(seed=s)[0] for s in range(40)])
    assert starts.min() >= -0.5 and starts.max() <= 0.25 and starts.std() > 0.1


def test_the_training_task_with_loss_and_a_switch():
    """train.alpha2 and train.p_bar: each episode's α2, t_d and p̄ come with reset's info; the plant
    steps with A_w(α2) from t_d on and without the command when the packet is lost."""
    plant = NumpyPlant()
    env = gym.make("rl_vs_aqc/QuantizedPlant-v0", episode_len=60,
                   overrides=["train.alpha2=[2,4]", "train.p_bar=[0.3,0.5]", "train.T_h=1e4"])
    lost, switches = 0, set()
    for seed in range(3):
        _, info = env.reset(seed=seed)
        assert 2 <= info["alpha2"] <= 4 and 10 <= info["t_d"] <= 30 and 0.3 <= info["p_bar"] <= 0.5
        n, _, etas = _run(env, stabilizing, plant, T_h=1e4, episode_len=60, info=info)
        assert n > info["t_d"]  # the switch happened within the episode
        lost += etas.count(False)
        switches.add(info["t_d"])
    assert lost > 10 and len(switches) > 1


def test_the_evaluation_task_is_the_evaluation_env():
    """The controller is on from k = 1 (u(0) is not applied), episodes end only at divergence
    (‖x‖ ≥ eval.x_div, not at T_h) or at eval.horizon; loss and the switch at t_d = 10 to α2 = 2."""
    plant = NumpyPlant()
    env = gym.make("rl_vs_aqc/QuantizedPlantEvalLossSwitch-v0", horizon=40)
    obs, info = env.reset(seed=11, options={"x0": [1.0, -1.0]})
    assert obs.tolist() == [1.0, -1.0]
    n, flags, etas = _run(env, stabilizing, plant, T_h=20.0, episode_len=40, k_on=1,
                          info={"alpha2": 2.0, "t_d": 10})
    assert n == 40 and flags[-1] == (False, True) and etas.count(False) > 0
    # past T_h the reward is −100, yet the episode goes on until x_div
    far = gym.make("rl_vs_aqc/QuantizedPlantEval-v0", horizon=300, overrides=["eval.x_div=500"])
    far.reset(seed=0, options={"x0": [1.0, -1.0]})
    n, flags, _ = _run(far, lambda x, k: 0.0, plant, T_h=20.0, episode_len=300, x_div=500.0, k_on=1,
                       info={"alpha2": 1.5})
    assert flags[-1] == (True, False) and n < 300
    # the same seed gives the same episode: x0 draw and channel stream
    a, ia = env.reset(seed=5)
    b, ib = env.reset(seed=5)
    assert a.tolist() == b.tolist() and ia == ib and env.reset(seed=6)[1] != ia


@pytest.mark.slow  # Stable-Baselines3 (an optional extra) training: .ci/run runs it after make test
def test_sb3_example_and_policy_adapter(tmp_path):
    """examples/sb3_td3.py on a small budget trains SB3's TD3 on the Gymnasium plant and evaluates it
    beside AQC; ``policy=sb3:PATH`` puts the saved agent into a run as controller "sb3", with the same
    records as the Python call; a missing or foreign file is refused in one line."""
    pytest.importorskip("stable_baselines3")
    import runpy

    from rl_vs_aqc.config import ConfigError
    from rl_vs_aqc.run.evaluate import evaluate as evaluate_grid
    from rl_vs_aqc.sb3 import algorithm, load

    example = runpy.run_path(str(ROOT / "examples" / "sb3_td3.py"))
    out = tmp_path / "td3.zip"
    stable = example["main"](["--steps", "300", "--out", str(out), "alpha2=[1.5]", "t_d=[10]"])
    assert set(stable) == {"aqc", "sb3_td3"} and stable["aqc"] == 3
    assert algorithm(out) == "td3"
    cfg, _ = compose_config([f"policy=sb3:{tmp_path / 'td3'}", "scenario.controllers=[aqc]", "t_d=[10]"])
    assert cfg.sb3 == str(out) and cfg.policy is None  # PATH without .zip, as SB3's save names it
    recs = evaluate_grid(cfg).records
    mine = [r for r in recs if r["controller"] == "sb3"]
    again = rl_vs_aqc.evaluate(["t_d=[10]"], policy=load(out), name="sb3", controllers=[])
    assert len(mine) == 3 and [r["iae"] for r in mine] == [r["iae"] for r in again]
    with pytest.raises(ConfigError, match="names no file"):
        compose_config([f"policy=sb3:{tmp_path / 'nope.zip'}"])
    (tmp_path / "junk.zip").write_text("not a zip")
    with pytest.raises(ConfigError, match="not a Stable-Baselines3 model"):
        compose_config([f"policy=sb3:{tmp_path / 'junk.zip'}"])
