"""Certificates (rl_vs_aqc/run/certify.py): the sector bounds against dense sampling, the equilibrium
against its fixed-point equation, a stabilizing and two destabilizing gains, soundness against
simulation from the boundary of each certified E, and the quantized and AQC entries."""

from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import linear_actor

import rl_vs_aqc
from rl_vs_aqc.certificates import LMI_MARGIN
from rl_vs_aqc.controllers.networks import Actor
from rl_vs_aqc.design import design_aqc, max_guaranteed_loss
from rl_vs_aqc.plant import second_order
from rl_vs_aqc.run import certify
from rl_vs_aqc.run.certify import (
    boundary_states,
    certify_actor,
    certify_actor_quantized,
    certify_aqc,
    check_against_simulation,
    sample_states,
    within,
)
from rl_vs_aqc.verdicts import tail_length

ROOT = Path(__file__).resolve().parents[1]
H, TAIL, TOL = 300, tail_length(300, 0.1), 0.1
FAST = {"rhos": (0.98,), "regions": (0.1, 0.5, 2.0)}  # a small search grid for the tests
M2_MAX = 1 + 3.0 * 1.3 ** 4  # the paper's coarsest level: 9.57


def _plant(alpha2):
    A, B = second_order(alpha2, -0.5, 0.4)
    return A.numpy(), B.numpy()


def test_the_deadbeat_gain_is_certified_and_destabilizing_gains_are_not():
    A, B = _plant(1.5)
    good = certify_actor(linear_actor([3.75, -1.25]), A, B, TOL, H, TAIL, **FAST)
    assert good.certified and good.radius > 1 and good.steps_to_tol <= H - TAIL
    P = np.asarray(good.P)
    assert np.all(np.linalg.eigvalsh(P) > 0)
    for K in ([0.0, 0.0], [-3.75, 1.25]):  # no control on the unstable plant; the opposite sign
        bad = certify_actor(linear_actor(K), A, B, TOL, H, TAIL, **FAST)
        assert not bad.certified and bad.P is None and "no region size" in bad.reason


def _simulate(actor, alpha2, x0):
    recs = rl_vs_aqc.evaluate([f"alpha2=[{alpha2}]", "t_d=[0]", "controller.k_on=0", "quantizer.enabled=false",
                               "x0=" + str([[float(v) for v in s] for s in x0]).replace(" ", "")],
                              policy=actor, name="learned", controllers=[])
    return recs


def zoo_actor(seed: int) -> Actor:
    """The shipped DDPG policy of a training seed (rl_vs_aqc/zoo/, the quick preset)."""
    import json

    from rl_vs_aqc.training.policy_cache import load_policy

    for d in sorted((Path(rl_vs_aqc.__file__).parent / "zoo").iterdir()):
        if (d / "meta.json").is_file() and json.loads((d / "meta.json").read_text())["fingerprint"]["seed"] == seed:
            return load_policy(d)[0]
    raise LookupError(seed)


@pytest.mark.parametrize("K, alpha2", [([3.75, -1.25], 1.5), ([4.0, -1.0], 2.0), ("zoo seed 0", 1.5)])
def test_no_certificate_is_contradicted_from_its_boundary(K, alpha2):
    """Initial states on the boundary of each certified E, simulated on the certified plant from
    k = 0 with the controller on from k = 0 and no quantizer: every rollout is stable by the verdict.
    The trained DDPG actor of seed 0 (25 tanh units, μ(0) ≠ 0) is certified on its training plant."""
    A, B = _plant(alpha2)
    actor = zoo_actor(0) if isinstance(K, str) else linear_actor(K, bias=0.0005)
    grid = {"rhos": (0.98,), "regions": (0.5, 1.0)} if isinstance(K, str) else FAST
    cert = certify_actor(actor, A, B, TOL, H, TAIL, alpha2=alpha2, **grid)
    assert cert.certified, cert.reason
    x0 = boundary_states(cert, 24)
    P, c = np.asarray(cert.P), np.asarray(cert.center)
    np.testing.assert_allclose(np.einsum("ij,jk,ik->i", x0 - c, P, x0 - c), cert.level, rtol=1e-9)
    recs = _simulate(actor, alpha2, x0)
    assert len(recs) == 24 and all(r["stable"] for r in recs), [r["final_norm"] for r in recs]
    # the same states under no control diverge: the verdict can fail here
    bad = _simulate(linear_actor([0.0, 0.0]), alpha2, x0)
    assert not any(r["stable"] for r in bad)


def test_quantized_loop_says_no_common_V_only_when_proven_twice():
    A, B = _plant(1.5)
    q = certify_actor_quantized(linear_actor([3.75, -1.25]), A, B, M2_MAX, alpha2=1.5)
    # ρ(A + gBK_g) at the sector's ends: 0 (deadbeat) at g = 1, > 1 at g = M2: an unstable vertex proves it
    assert q.extra["spectral_radius"][0] < 1e-2 and q.extra["spectral_radius"][1] > 1
    assert not q.certified and q.extra["proof"] == "unstable vertex"
    assert "no common quadratic Lyapunov function of the linearized sector loop" in q.reason
    assert "cannot exist" not in q.reason
    # both vertices stable, yet no common V (found by a random search): Clarabel and SCS must both say so
    A2, K2 = np.array([[0.803, -0.494], [1.458, -1.056]]), [-0.331, 0.468]
    both = certify_actor_quantized(linear_actor(K2), A2, B, M2_MAX)
    assert max(both.extra["spectral_radius"]) < 1
    assert (both.extra["status"], both.extra["status_scs"], both.extra["proof"]) == (
        "infeasible", "infeasible", "Clarabel and SCS infeasible")
    assert "no common quadratic Lyapunov function" in both.reason
    # a stable plant with a small gain: the sector test passes, nothing is claimed
    stable = np.array([[0.5, 0.1], [0.0, 0.5]])
    ok = certify_actor_quantized(linear_actor([0.01, 0.0]), stable, B, M2_MAX)
    assert not ok.certified and ok.reason.startswith("not found") and ok.extra["status"] == "optimal"
    assert ok.extra["proof"] is None


@pytest.mark.parametrize("clarabel, scs", [("infeasible_inaccurate", "infeasible"), ("infeasible", "optimal"),
                                           ("infeasible", "infeasible_inaccurate")])
def test_one_solvers_infeasibility_alone_is_not_found(monkeypatch, clarabel, scs):
    """Stable vertices and a solver's word that a second one does not confirm: "not found"."""
    monkeypatch.setattr(certify, "_vertex_lmi_status", lambda A, B, K, g, solver: clarabel if solver == "CLARABEL"
                        else scs)
    A2, K2 = np.array([[0.803, -0.494], [1.458, -1.056]]), [-0.331, 0.468]
    q = certify_actor_quantized(linear_actor(K2), A2, _plant(1.5)[1], M2_MAX)
    assert q.extra["proof"] is None and q.reason.startswith("not found") and "no common" not in q.reason


def test_an_ellipsoid_certifies_only_inside_x_div():
    A, B = _plant(1.5)
    good = certify_actor(linear_actor([3.75, -1.25]), A, B, TOL, H, TAIL, **FAST)
    reach = good.extra["outer_reach"]
    assert good.certified and good.extra["lmi_max_eig"] <= -LMI_MARGIN and good.radius > 0
    # the verdict's divergence bound inside that E: a smaller region's E, inside x_div, or none at all
    smaller = certify_actor(linear_actor([3.75, -1.25]), A, B, TOL, H, TAIL, x_div=0.99 * reach, **FAST)
    assert smaller.certified and smaller.extra["outer_reach"] < 0.99 * reach
    none = certify_actor(linear_actor([3.75, -1.25]), A, B, TOL, H, TAIL, x_div=0.1, **FAST)
    assert not none.certified and "x_div" in none.reason


@pytest.mark.parametrize("K, alpha2", [([3.75, -1.25], 1.5), ("zoo seed 0", 1.5)])
def test_a_certified_E_contracts_by_rho_in_one_step_of_the_true_loop(K, alpha2):
    """An independent check of the LMI: 4,000 states of E, one step of the actual (tanh) closed
    loop in float64: V(δ⁺) ≤ ρ²V(δ) and δ⁺ stays in E."""
    A, B = _plant(alpha2)
    actor = zoo_actor(0) if isinstance(K, str) else linear_actor(K, bias=0.0005)
    grid = {"rhos": (0.98,), "regions": (0.5, 1.0)} if isinstance(K, str) else FAST
    cert = certify_actor(actor, A, B, TOL, H, TAIL, alpha2=alpha2, **grid)
    assert cert.certified, cert.reason
    s = sample_states(cert, boundary=1000, interior=3000, ball=0)
    x = np.concatenate([s["boundary"], s["interior"]])
    net = actor.double()
    with torch.no_grad():
        u = net(torch.as_tensor(x)).numpy()
    xn = x @ A.T + u @ B.T
    P, c = np.asarray(cert.P), np.asarray(cert.center)
    V, Vn = (np.einsum("ij,jk,ik->i", y - c, P, y - c) for y in (x, xn))
    assert np.all(Vn <= cert.rate ** 2 * V + 1e-12) and np.all(within(cert, xn))
    assert np.all(within(cert, s["boundary"] + 0.999 * (c - s["boundary"])))


def _check_cfg(tmp_path, x0):
    from helpers import compose_cfg

    return compose_cfg(tmp_path, "x0=" + str(x0).replace(" ", ""), "alpha2=[1.5]")[0]


def test_a_certificate_enlarged_by_hand_is_contradicted_and_x0_outside_claim_nothing(tmp_path):
    """The honest deadbeat certificate: every sampled state (boundary, interior, ball; float32 and
    float64) stable, the test x0 inside E counted as agreeing, the one outside counted apart. The
    same E enlarged by hand (level × 10⁶) claims states from which the saturated actor diverges:
    the sampled states and the test x0 now inside it contradict it."""
    A, B = _plant(1.5)
    actor = linear_actor([3.75, -1.25])
    cert = certify_actor(actor, A, B, TOL, H, TAIL, controller="ddpg", alpha2=1.5, train_seed=0, **FAST)
    assert cert.certified
    far = [300.0, -300.0]  # saturates the actor: diverges
    near = (np.asarray(cert.center) + 0.5 * (boundary_states(cert, 4)[0] - np.asarray(cert.center))).tolist()
    cfg = _check_cfg(tmp_path, [near, far])
    samples = {"boundary": 16, "interior": 32, "ball": 32}
    honest = check_against_simulation(cfg, [cert.as_dict()], {("ddpg", 0): actor}, samples)
    assert honest["contradicted"] == [] and honest["certified"] == honest["tried"] == 1
    for kind, n in samples.items():
        assert honest["sampled"][kind] == {"float32": {"rollouts": n, "unstable": 0},
                                           "float64": {"rollouts": n, "unstable": 0}}
    assert honest["test_x0"] == {"inside": 1, "inside_unstable": 0, "outside": 1, "outside_stable": 0}
    assert honest["agree"] == 1
    fake = {**cert.as_dict(), "level": cert.level * 1e6, "radius": cert.radius * 1e3}
    assert within(fake, np.array([far]))[0]
    bad = check_against_simulation(cfg, [fake], {("ddpg", 0): actor}, samples)
    (entry,) = bad["contradicted"]
    by = {(b["states"], b["precision"]) for b in entry["by"]}
    assert ("test x0", "float32") in by and ("interior", "float64") in by and ("ball", "float32") in by
    assert bad["test_x0"]["inside_unstable"] == 1 and bad["agree"] == 1
    # a tried entry that is not certified claims nothing: its test x0 all count as outside
    none = {**cert.as_dict(), "certified": False}
    quiet = check_against_simulation(cfg, [none], {("ddpg", 0): actor}, samples)
    assert quiet["contradicted"] == [] and quiet["test_x0"]["outside"] == 2 and quiet["agree"] == 0
    assert quiet["sampled"]["ball"]["float32"]["rollouts"] == 0


def test_aqc_and_ac_entries_come_from_theorem_1():
    A, B = _plant(1.5)
    d = design_aqc(torch.as_tensor(A), torch.as_tensor(B))
    Aw, _ = _plant(2.0)
    sigma = max(np.linalg.norm(A, 2), np.linalg.norm(Aw, 2))
    p_star = float(max_guaranteed_loss(d.P, d.R, d.gamma, sigma))
    ac = certify_aqc("ac", 2.0, d.P.numpy(), p_star, quantized=False)
    aqc = certify_aqc("aqc", 2.0, d.P.numpy(), p_star, quantized=True)
    np.testing.assert_allclose(ac.P, [[1, 0], [0, 2]], atol=1e-9)  # the paper's P = diag(1, 2)
    assert not ac.certified and ac.asymptotic and ac.radius == float("inf")
    assert ac.extra["max_guaranteed_p_bar"] == pytest.approx(0.0613, abs=1e-4)  # SPEC: p̄ < 0.0613 at α2 = 2
    assert not aqc.certified and not aqc.asymptotic and "sector_condition" in aqc.reason
    # why AC's asymptotic guarantee is not the verdict: at α2 = 20 from x0 = [100, −100] its
    # transient passes x_div = 1e6 before the gain adapts (the verdict says diverged)
    far = rl_vs_aqc.evaluate(["alpha2=[20]", "t_d=[0]", "controller.k_on=0", "quantizer.enabled=false",
                              "x0=[[100.0,-100.0]]"], controllers=["ac"])
    assert not far[0]["stable"] and far[0]["peak_norm"] > 1e6


@pytest.mark.slow  # two certificates on the full search grid (about a minute): .ci/run runs it after make test
def test_cli_certify_writes_the_certificates(tmp_path):
    """``certify=true`` on the shipped seed-0 DDPG policy at its training plant α2 = 1.5: one entry
    per (controller, α2, quantized) with the issue's fields; the unquantized loop is certified, and
    its E is the one certify_actor finds; a bad value is refused in one line."""
    import json
    import subprocess
    import sys

    out = tmp_path / "run"
    p = subprocess.run([sys.executable, "train.py", "scenario=compare", "certify=true", "alpha2=[1.5]",
                        "seeds=[0]", "t_d=[10]", f"hydra.run.dir={out}"], cwd=ROOT, capture_output=True, text=True)
    assert p.returncode == 0, p.stderr[-2000:]
    certs = json.loads((out / "metrics.json").read_text())["certificates"]
    assert [(c["controller"], c["quantized"]) for c in certs] == [
        ("aqc", True), ("ac", False), ("ddpg", False), ("ddpg", True)]
    for c in certs:
        assert {"controller", "alpha2", "quantized", "certified", "P", "level", "ultimate_bound", "radius",
                "method", "reason"} <= set(c) and c["alpha2"] == 1.5
    ddpg = certs[2]
    assert ddpg["certified"] and ddpg["train_seed"] == 0 and ddpg["radius"] > 0.5
    A, B = _plant(1.5)
    again = certify_actor(zoo_actor(0), A, B, TOL, H, TAIL)
    np.testing.assert_allclose(ddpg["P"], again.P, rtol=1e-6)
    assert "certificate ddpg seed 0 α2=1.5 no quantizer: certified" in p.stdout
    bad = subprocess.run([sys.executable, "train.py", "certify=maybe"], cwd=ROOT, capture_output=True, text=True)
    assert bad.returncode == 2 and "certify" in bad.stderr and "true or false" in bad.stderr


@pytest.mark.slow  # a minute of certificates: .ci/run runs it after make test
def test_table1_gains_certified_rows_and_none_is_contradicted(tmp_path):
    """experiment=table1 with the shipped seeds 0 and 1 at α2 = 1, 1.5, 2: table1.md has the certified
    rows, certificates.json the soundness check (no certified E contradicted by the 24 rollouts from
    its boundary) and the agreement with the test x0; the summary section renders those numbers."""
    import json

    from rl_vs_aqc.api import compose_raw
    from rl_vs_aqc.config import validate
    from rl_vs_aqc.pipeline import run
    from rl_vs_aqc.report.summary import certificate_lines

    raw = compose_raw(["experiment=table1", "alpha2=[1,1.5,2]", "seeds=[0,1]", "eval.n_seeds=2",
                       "t_d=[10,20]"])
    run(validate(raw), tmp_path, raw, progress_bar=False)
    md = (tmp_path / "table1.md").read_text()
    assert "| DDPG certified, v = u | " in md and "| DDPG certified, q(u) | 0/2 | 0/2 | 0/2 |" in md
    assert "| AC Theorem 1 (asymptotic) | yes | yes | yes |" in md
    data = json.loads((tmp_path / "certificates.json").read_text())
    certs, check = data["certificates"], data["check"]
    plain = [c for c in certs if c["controller"] == "ddpg" and not c["quantized"]]
    n_cert = sum(c["certified"] for c in plain)
    assert n_cert >= 3 and check["certified"] == n_cert and check["contradicted"] == []
    for kind, n in certify.SAMPLES.items():
        assert all(check["sampled"][kind][p] == {"rollouts": n * n_cert, "unstable": 0} for p in ("float32", "float64"))
    row = [ln for ln in md.splitlines() if ln.startswith("| DDPG certified, v = u")][0]
    assert sum(int(cell.split("/")[0]) for cell in row.split("|")[2:-1]) == n_cert
    tx = check["test_x0"]
    assert tx["inside"] + tx["outside"] == 3 * check["tried"] and check["agree"] == tx["inside"] - tx["inside_unstable"]
    text = "\n".join(certificate_lines(data))
    assert f"{n_cert} of {len(plain)} (seed, α2) certified" in text and "0 certificates contradicted" in text
