"""Stability certificates for a controller on one plant x⁺ = A x + B v, beside the simulations.

Learned loop without quantizer (v = μ(x), the actor of eq:actor_compact)
    The closed loop has an equilibrium x* = A x* + B μ(x*) near the origin (μ(0) ≠ 0 in general;
    found by Newton's method). In δ = x − x* the network's deviations are
    w₁ = tanh(v₁* + W₁δ) − tanh(v₁*), w₂ = tanh(v₂* + W₂w₁) − tanh(v₂*), δ⁺ = A δ + B u_max w₂.
    On a region where |W₁δ|ᵢ ≤ Δ₁ᵢ each activation lies in a local sector,
    (wᵢ − αᵢvᵢ)(βᵢvᵢ − wᵢ) ≥ 0 (quadratic constraints in the style of the paper's R22, Fazlyab et
    al. / Yin, Seiler, Arcak): αᵢ is the smallest chord slope of tanh from vᵢ* over ±Δᵢ (the chord
    slope is unimodal, so it is the smaller of the two end chords and tanh′(vᵢ*)), βᵢ the largest
    tanh′ on the interval; layer 2's interval follows from layer 1's by interval arithmetic.
    The S-procedure gives one LMI in P ≻ 0 and multipliers λ ≥ 0:
        Fᵀ P F − ρ² diag(P, 0) + Σ λ-weighted sector forms ⪯ 0,   F = [A, 0, B u_max],
    with E = {δ : δᵀPδ ≤ 1} inside the region (Wᵢ P⁻¹ Wᵢᵀ ≤ Δᵢ², a Schur complement), so E is
    invariant and V = δᵀPδ contracts by ρ² each step: every trajectory from E converges to x*.
    Our verdict (max ‖x‖ over the last ``tail_fraction`` of ``horizon`` steps ≤ ``tol``, peak below
    ``x_div``) then holds when ‖x*‖ + ρᵏ·√(level/λmin(P)) ≤ tol from the tail's first step on and E
    stays inside ‖x‖ < x_div; only then, and when E holds a ball about 0 (its inner radius exceeds
    ‖x*‖), is it ``certified``. The largest ball around 0 inside E is maximised over a grid of
    region sizes and rates; every solution is re-checked in numpy before it is believed: the LMI's
    largest eigenvalue at most −``LMI_MARGIN``, P ≻ 0, and E's level shrunk below 1 where the
    solver's P leaves it a rounding error outside the region.

Learned loop with the quantizer (v = q(u), Alg. 2's trajectory rule)
    The rule lets q(u)/u take any value in [1, M2_max] (M2_max = 1 + â μ^{j_max}). Near x*, in
    δ = x − x*, the loop is δ⁺ ≈ (A + gBK)δ + (g − 1)Bμ(x*) with K = ∂μ/∂x(x*) and g in that
    sector; dropping the offset gives the linearized sector loop δ⁺ = (A + gBK)δ, which has a common quadratic Lyapunov
    function only if the vertex LMI (A + gBK)ᵀP(A + gBK) ≺ P, g ∈ {1, M2_max}, is feasible (it is
    affine in g). Its absence is stated only when proven twice over (an unstable vertex, or Clarabel
    and SCS both infeasible), else "not found"; either way it concerns that linearization, not the
    nonlinear quantized loop. Using more of the quantizer's structure (its finite level set, the
    rule's choice) is not implemented here.

AQC and AC (Theorem 1, thm:aqc)
    The design's P, K_g = −(BᵀPB)⁻¹BᵀPA and the packet-loss bound (eq:packet_bound) with
    σ̄_A = max(‖A‖₂, ‖A_w‖₂): x(k) → 0 for every x0 (asymptotic, no bound on the transient or on
    the time to reach tol), provided the sector condition (eq:sector_condition) holds at every step,
    which AC (no quantizer) meets trivially and the AQC's rule enforces only when some level
    qualifies (a run-time condition, counted by ``sector_violations``).
"""

from __future__ import annotations

import copy
import dataclasses
import math
from dataclasses import asdict, dataclass, field

import numpy as np
import torch

from rl_vs_aqc.certificates import (
    LMI_MARGIN,
    actor_weights,
    equilibrium,
    in_ellipsoid,
    inside,
    recheck,
    refusal,
    sector_form,
    sector_loop,
)
from rl_vs_aqc.controllers.actor_policy import ActorPolicy
from rl_vs_aqc.controllers.networks import Actor
from rl_vs_aqc.controllers.recurrent import RecurrentActor
from rl_vs_aqc.design import max_guaranteed_loss
from rl_vs_aqc.envs.build import make_levels, make_plants
from rl_vs_aqc.evaluation.grid import make_grid
from rl_vs_aqc.run.evaluate import evaluate
from rl_vs_aqc.verdicts import tail_length

RHOS = (0.99, 0.98)                         # contraction rates tried (V shrinks by ρ² a step)
REGIONS = tuple(np.geomspace(0.1, 10.0, 7))   # region sizes κ tried: |W₁ᵢδ| ≤ κ‖W₁ᵢ‖


@dataclass
class Certificate:
    """One certificate: ``certified`` (our verdict's meaning, practical stability within the
    horizon) only when an invariant, contracting E = {x : (x − x*)ᵀP(x − x*) ≤ level} was found that
    contains the ball of ``radius`` about 0 and brings every trajectory from it within ``tol``
    before the verdict's tail (``steps_to_tol``); else the ``reason``. ``asymptotic``: a guarantee
    that x(k) converges (to x*, from ``radius``), with no bound on the transient or its time: E's
    for a certified learned loop, Theorem 1's for AC."""

    controller: str
    alpha2: float
    quantized: bool
    certified: bool
    method: str
    reason: str
    P: list | None = None
    level: float | None = None
    center: list | None = None
    ultimate_bound: float | None = None
    radius: float | None = None
    rate: float | None = None
    steps_to_tol: int | None = None
    train_seed: int | None = None
    asymptotic: bool = False
    extra: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return asdict(self)


# ------------------------------------------------------------------ unquantized learned loop
def _solve_region(A, B, W1, W2, u_max, v1, v2, kappa: float, rho: float):
    """The largest-ball E for region size κ and rate ρ (Clarabel), re-checked in numpy
    (:func:`rl_vs_aqc.certificates.recheck`): (P, level, info) with E = {δᵀPδ ≤ level} inside the
    region, or None."""
    import cvxpy as cp

    loop = sector_loop(A, B, W1, W2, u_max, v1, v2, kappa)
    n, n1, m = A.shape[0], W1.shape[0], W2.shape[0]
    P = cp.Variable((n, n), symmetric=True)
    lam1, lam2, t = cp.Variable(n1, nonneg=True), cp.Variable(m, nonneg=True), cp.Variable()
    Pz = cp.bmat([[P, np.zeros((n, n1 + m))], [np.zeros((n1 + m, n)), np.zeros((n1 + m, n1 + m))]])
    lmi = loop.F.T @ P @ loop.F - rho ** 2 * Pz + sector_form(loop.V1, loop.E1, loop.a1, loop.b1, cp.diag(lam1)) \
        + sector_form(loop.V2, loop.E2, loop.a2, loop.b2, cp.diag(lam2))
    cons = [0.5 * (lmi + lmi.T) << -2 * LMI_MARGIN * np.eye(n + n1 + m), P >> 1e-6 * np.eye(n), P << t * np.eye(n)]
    for i in range(n1):  # E inside the region: W₁ᵢ P⁻¹ W₁ᵢᵀ ≤ Δ₁ᵢ²
        cons.append(cp.bmat([[np.array([[loop.d1[i] ** 2]]), W1[i:i + 1, :]], [W1[i:i + 1, :].T, P]]) >> 0)
    prob = cp.Problem(cp.Minimize(t), cons)
    try:
        prob.solve(solver=cp.CLARABEL)
    except cp.SolverError:
        return None
    if prob.status not in ("optimal", "optimal_inaccurate") or P.value is None:
        return None
    checked = recheck(loop, P.value, lam1.value, lam2.value, rho)
    if checked is None:
        return None
    top, level = checked
    return 0.5 * (P.value + P.value.T), level, {"kappa": kappa, "rho": rho, "lmi_max_eig": top}


def certify_actor(actor: Actor, A, B, tol: float, horizon: int, tail: int, controller: str = "ddpg",
                  alpha2: float = math.nan, train_seed: int | None = None, rhos: tuple = RHOS,
                  regions: tuple = REGIONS, x_div: float = math.inf) -> Certificate:
    """The unquantized loop x⁺ = A x + B μ(x) (see the module's docstring); ``tail``: the verdict's
    tail length in steps (it starts at step horizon − tail); ``rhos`` × ``regions``: the search grid.
    A candidate E certifies only if it holds a ball about 0 (inner radius > ‖x*‖), stays inside
    ‖x‖ < ``x_div`` (the verdict's divergence bound) and reaches tol before the tail."""
    A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
    base = dict(controller=controller, alpha2=alpha2, quantized=False, train_seed=train_seed,
                method="local sector QCs of the actor's activations (eq:actor_compact), S-procedure LMI")
    x_star = equilibrium(actor, A, B)
    if x_star is None:
        return Certificate(certified=False, reason="no closed-loop equilibrium found (Newton from 0 diverged)", **base)
    bound = float(np.linalg.norm(x_star))
    if bound >= tol:
        return Certificate(certified=False, center=x_star.tolist(), ultimate_bound=bound,
                           reason=f"the equilibrium ‖x*‖ = {bound:.3g} lies outside tol = {tol}", **base)
    W1, b1, W2, b2, u_max = actor_weights(actor)
    v1 = W1 @ x_star + b1
    v2 = W2 @ np.tanh(v1) + b2
    k_tail = horizon - tail - 1  # the tail's first step, one early to be safe about the indexing
    best, refused = None, set()
    for rho in rhos:  # (feasibility is not monotone in κ: every size is tried)
        for kappa in regions:
            got = _solve_region(A, B, W1, W2, u_max, v1, v2, kappa, rho)
            if got is None:
                continue
            P, level, info = got
            eig = np.linalg.eigvalsh(P)
            inner, outer = math.sqrt(level / eig.max()), math.sqrt(level / eig.min())
            # ‖δ_k‖ ≤ ρᵏ·outer from anywhere in E; within tol − ‖x*‖ from step k on
            k = math.ceil(math.log((tol - bound) / outer) / math.log(rho)) if outer > tol - bound else 0
            why = refusal(inner, outer, bound, k, k_tail, x_div)
            if why:
                refused.add(why)
            elif best is None or inner > best[2]:
                best = (P, level, inner, outer, info, k)
    if best is None:
        why = "; ".join(sorted(refused)) if refused else "no feasible LMI"
        return Certificate(certified=False, center=x_star.tolist(), ultimate_bound=bound,
                           reason=f"no region size and rate on the grid certifies ({why})", **base)
    P, level, inner, outer, info, k = best
    return Certificate(certified=True, asymptotic=True, P=P.tolist(), level=level, center=x_star.tolist(),
                       ultimate_bound=bound, radius=inner - bound, rate=info["rho"], steps_to_tol=k,
                       reason=f"E = {{(x − x*)ᵀP(x − x*) ≤ {level:.6g}}} invariant, V contracts by ρ² = "
                              f"{info['rho'] ** 2:.4g} (LMI ⪯ {info['lmi_max_eig']:.3g}·I < −{LMI_MARGIN:g}·I); "
                              f"contains the ball ‖x‖ ≤ {inner - bound:.3g} about 0",
                       extra={"kappa": info["kappa"], "ball_about_center": inner, "outer_reach": bound + outer,
                              "lmi_max_eig": info["lmi_max_eig"], "lmi_margin": LMI_MARGIN}, **base)


def boundary_states(cert: Certificate, count: int) -> np.ndarray:
    """``count`` states on the boundary of a certificate's E: x* + L⁻ᵀu with P/level = L Lᵀ, ‖u‖ = 1
    (u at evenly spaced angles in 2-D; Gaussian directions, seeded, otherwise)."""
    return in_ellipsoid(np.asarray(cert.center), np.asarray(cert.P) / cert.level, count,
                         np.random.default_rng(0), surface=True)


def sample_states(cert: Certificate, boundary: int, interior: int, ball: int, seed: int = 0) -> dict[str, np.ndarray]:
    """The states a certificate claims, by where they lie: ``boundary`` on E's boundary, ``interior``
    uniform inside E, ``ball`` uniform in the ball ‖x‖ ≤ ``radius`` about 0 (seeded)."""
    rng = np.random.default_rng(seed)
    n = len(cert.center)
    return {"boundary": boundary_states(cert, boundary),
            "interior": in_ellipsoid(np.asarray(cert.center), np.asarray(cert.P) / cert.level, interior, rng, False),
            "ball": in_ellipsoid(np.zeros(n), np.eye(n) / cert.radius ** 2, ball, rng, False)}


def within(cert: Certificate | dict, x: np.ndarray) -> np.ndarray:
    """Whether each state of ``x`` lies in a certificate's E."""
    c = cert if isinstance(cert, dict) else asdict(cert)
    return inside(c["center"], c["P"], c["level"], x)


# ------------------------------------------------------------------ quantized learned loop
def _vertex_lmi_status(A: np.ndarray, B: np.ndarray, K: np.ndarray, gains: tuple[float, ...], solver: str) -> str:
    """The status of the vertex LMI P ⪰ I, (A + gBK)ᵀP(A + gBK) ≺ P for each g of ``gains`` (as
    [[P, AclᵀP], [P·Acl, P]] ≻ 0), solved by ``solver``."""
    import cvxpy as cp

    n = A.shape[0]
    P = cp.Variable((n, n), symmetric=True)
    cons = [P >> np.eye(n)]
    for g in gains:
        Acl = A + g * B @ K
        cons.append(cp.bmat([[P, Acl.T @ P], [P @ Acl, P]]) >> 1e-6 * np.eye(2 * n))
    prob = cp.Problem(cp.Minimize(cp.trace(P)), cons)
    try:
        prob.solve(solver=solver)
    except cp.SolverError as e:
        return f"solver error ({e})"
    return str(prob.status)


def certify_actor_quantized(actor: Actor, A, B, m2_max: float, controller: str = "ddpg",
                            alpha2: float = math.nan, train_seed: int | None = None) -> Certificate:
    """The quantized loop's sector test (see the module's docstring), never ``certified`` here. It
    says "no common quadratic Lyapunov function of the linearized sector loop" only when that is
    proven twice over: a vertex A + gBK with spectral radius ≥ 1 (then no V exists at all), or
    Clarabel and, independently, SCS both finding the vertex LMI infeasible (status ``infeasible``,
    not ``infeasible_inaccurate``); otherwise "not found". The linearization is x⁺ = (A + gBK)x: it
    drops the (g − 1)Bμ(x*) offset, so it says nothing of the nonlinear quantized loop."""
    A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
    base = dict(controller=controller, alpha2=alpha2, quantized=True, train_seed=train_seed,
                method="common quadratic V for the linearized sector loop x⁺ = (A + gBK)x, g ∈ [1, M2_max] "
                       "(vertex LMI; the (g − 1)Bμ(x*) offset dropped)")
    x_star = equilibrium(actor, A, B)
    at = torch.as_tensor(x_star if x_star is not None else np.zeros(A.shape[0]))
    with torch.no_grad():
        K = copy.deepcopy(actor).double().local_gain(at).numpy().reshape(B.shape[1], A.shape[0])
    gains = (1.0, m2_max)
    radii = [float(max(abs(np.linalg.eigvals(A + g * B @ K)))) for g in gains]
    clarabel = _vertex_lmi_status(A, B, K, gains, "CLARABEL")
    scs = _vertex_lmi_status(A, B, K, gains, "SCS") if clarabel.startswith("infeasible") else None
    evidence = {"K": K.tolist(), "m2_max": m2_max, "status": clarabel, "status_scs": scs, "spectral_radius": radii}
    sector = f"q(u)/u ∈ [1, {m2_max:.3g}]"
    if max(radii) > 1 + 1e-9:
        g = gains[int(np.argmax(radii))]
        evidence["proof"] = "unstable vertex"
        reason = (f"no common quadratic Lyapunov function of the linearized sector loop ({sector}): its vertex "
                  f"g = {g:.3g} is itself unstable, ρ(A + gBK) = {max(radii):.3g} (vertex LMI: Clarabel {clarabel})")
    elif clarabel == "infeasible" and scs == "infeasible":
        evidence["proof"] = "Clarabel and SCS infeasible"
        reason = (f"no common quadratic Lyapunov function of the linearized sector loop ({sector}): the vertex LMI "
                  f"is infeasible for Clarabel and for SCS, although each vertex is stable (ρ = "
                  f"{radii[0]:.3g}, {radii[1]:.3g})")
    else:
        evidence["proof"] = None
        found = "admits a common quadratic V" if clarabel in ("optimal", "optimal_inaccurate") else (
            f"is {clarabel} for Clarabel" + (f", {scs} for SCS" if scs else "") + ", unconfirmed")
        reason = (f"not found: the linearized sector loop ({sector}) {found}; a certificate of the nonlinear "
                  "quantized loop is not implemented")
    return Certificate(certified=False, reason=reason, center=None if x_star is None else x_star.tolist(),
                       extra=evidence, **base)


# ------------------------------------------------------------------ AQC and AC (Theorem 1)
def certify_aqc(controller: str, alpha2: float, P, p_star: float, quantized: bool) -> Certificate:
    """The AQC's (quantized) or AC's entry from Theorem 1 at η ≡ 1, with its packet-loss bound."""
    P = np.asarray(P, dtype=float)
    extra = {"max_guaranteed_p_bar": p_star}
    base = dict(controller=controller, alpha2=alpha2, quantized=quantized, P=P.tolist(), extra=extra,
                method="Theorem 1 (thm:aqc): V = xᵀPx of the Riccati design, eq:packet_bound")
    if quantized:
        return Certificate(certified=False, reason=(
            "Theorem 1 needs the sector condition (eq:sector_condition) at every step, which the rule "
            "meets only while some level qualifies: a run-time condition (records' sector_violations), "
            f"not an a-priori certificate; loss below p̄ = {p_star:.4g} is covered when it holds"), **base)
    return Certificate(certified=False, asymptotic=True, ultimate_bound=0.0, radius=math.inf, reason=(
        f"AC has no quantizer, so eq:sector_condition holds (Δ = 0); with η ≡ 1 (and p̄ < {p_star:.4g}) "
        "Theorem 1 gives x(k) → 0 from every x0, asymptotically: it bounds neither the transient (the "
        "verdict's x_div) nor the time to reach tol, so it does not certify the verdict"), **base)


# ------------------------------------------------------------------ a run's certificates
def for_run(cfg, design, learners: dict[tuple[str, int | None], Actor], give_up_after: int = 2) -> list[dict]:
    """A run's certificates (``certify=true``): for every α2 of the grid, each learner's actor
    (``learners[(algo, training seed)]``) without and with the quantizer, AC's and the AQC's entries; on the plant after
    the switch, A_w(α2), with the controller on from k = 0. A learner seed's unquantized loop is
    tried at the α2 in ascending order until ``give_up_after`` in a row were not certified; the
    larger α2 are then reported not certified, untried, with that reason."""
    ev = cfg.eval
    tail = tail_length(ev.horizon, ev.tail_fraction)
    m2_max = float(make_levels(cfg).m2.max())
    alphas = [math.nan] if cfg.plant.explicit else sorted(float(a) for a in cfg.alpha2)
    plants = make_plants(cfg, make_grid(alphas, [0.0], [0], [list(cfg.x0[0])], 1))  # (A, B) and A_w(α2), B_w
    A = plants.A[0].numpy()
    P = design.P[0].numpy()
    out = []
    misses: dict[tuple, list[float]] = {}  # a learner seed's α2 not certified in a row
    for alpha2, Aw, Bw in zip(alphas, plants.A_w.numpy(), plants.B_w.numpy(), strict=True):
        sigma = max(np.linalg.norm(A, 2), np.linalg.norm(Aw, 2))
        p_star = float(max_guaranteed_loss(design.P[0], design.R, design.gamma, sigma))
        for name in cfg.controllers:
            if name in ("aqc", "ac"):
                out.append(certify_aqc(name, alpha2, P, p_star, quantized=name == "aqc").as_dict())
        for (name, seed), actor in learners.items():
            if cfg.for_learner(name).algo.residual:
                for quantized in (False, True):
                    out.append(Certificate(name, alpha2, quantized, False, "—", train_seed=seed, reason=(
                        "the actor is a residual correction of AQC (algo.residual), whose gain adapts: the "
                        "loop is not the state feedback u = μ(x) a certificate is about")).as_dict())
                continue
            if isinstance(actor, RecurrentActor):
                for quantized in (False, True):
                    out.append(Certificate(name, alpha2, quantized, False, "—", train_seed=seed, reason=(
                        "the actor has a memory (algo.recurrent): its command depends on the past, not on "
                        "x(k) alone, so the state-feedback certificate does not apply")).as_dict())
                continue
            if actor.hidden.in_features != Aw.shape[0]:
                for quantized in (False, True):
                    out.append(Certificate(name, alpha2, quantized, False, "—", train_seed=seed, reason=(
                        "the actor observes the acknowledgement and the applied input (train.observe_ack, "
                        "algo.history): a state-feedback certificate does not apply")).as_dict())
                continue
            run = misses.setdefault((name, seed), [])
            if len(run) >= give_up_after:
                out.append(Certificate(name, alpha2, False, False, "not tried", train_seed=seed, reason=(
                    f"not tried: not certified at the {len(run)} smaller α2 = "
                    f"{', '.join(f'{a:g}' for a in run)} in a row")).as_dict())
            else:
                cert = certify_actor(actor, Aw, Bw, ev.tol, ev.horizon, tail, name, alpha2, seed, x_div=ev.x_div)
                misses[(name, seed)] = [] if cert.certified else [*run, alpha2]
                out.append(cert.as_dict())
            out.append(certify_actor_quantized(actor, Aw, Bw, m2_max, name, alpha2, seed).as_dict())
    return out


# ------------------------------------------------------------------ certificates against simulation
def simulate_unquantized(cfg, actor: Actor, alpha2: float, x0: np.ndarray, dtype: torch.dtype = torch.float32
                         ) -> list[dict]:
    """Records of ``actor`` (run in ``dtype``: float32 as the evaluation runs it, or float64) on
    A_w(α2) from each x0, in the certificates' setting: switched at k = 0, controller on from k = 0,
    no quantizer, η ≡ 1 (the run's plant, horizon and verdict)."""
    sim = dataclasses.replace(
        cfg, controllers=(), alpha2=(alpha2,), t_d=(0,), p_bar=(0.0,), x0=tuple(tuple(map(float, v)) for v in x0),
        experiment=None, certify=False, controller=dataclasses.replace(cfg.controller, k_on=0),
        quantizer=dataclasses.replace(cfg.quantizer, enabled=False),
        eval=dataclasses.replace(cfg.eval, n_seeds=1, trajectories=False, tb_traces=0, shard=None, fused=False))
    policy = ActorPolicy(copy.deepcopy(actor).to(dtype), gain=False, n_state=len(x0[0]))
    return evaluate(sim, extra={"learned": policy}).records


SAMPLES = {"boundary": 256, "interior": 1000, "ball": 1000}  # states simulated per certified E, by where
PRECISIONS = {"float32": torch.float32, "float64": torch.float64}


def check_against_simulation(cfg, certs: list[dict], actors: dict[tuple, Actor], samples: dict | None = None) -> dict:
    """Soundness and agreement of a run's unquantized learner certificates.

    Soundness: for each certified entry, the states it claims (``samples``: so many on E's boundary,
    uniform inside E and uniform in the certified ball about 0) simulated with the actor in float32
    (as the evaluation runs it) and in float64; any unstable rollout contradicts the certificate.
    Agreement: the test x0 simulated in the same setting, each judged by where it lies. A test x0
    inside a certified E must be stable (``agree``; unstable: a contradiction); one outside E (or
    of an entry not certified) claims nothing and is counted apart, stable or not. ``conservative``:
    the entries not certified yet stable from every test x0."""
    samples = SAMPLES if samples is None else samples
    sampled = {k: {p: {"rollouts": 0, "unstable": 0} for p in PRECISIONS} for k in samples}
    out = {"tried": 0, "certified": 0, "sampled": sampled, "contradicted": [], "agree": 0,
           "test_x0": {"inside": 0, "inside_unstable": 0, "outside": 0, "outside_stable": 0}, "conservative": []}
    x0 = np.asarray(cfg.x0, dtype=float)
    for c in certs:
        if c["quantized"] or c["controller"] in ("aqc", "ac") or c["method"] in ("—", "not tried"):
            continue
        actor = actors[(c["controller"], c["train_seed"])]
        out["tried"] += 1
        where = {"controller": c["controller"], "train_seed": c["train_seed"], "alpha2": c["alpha2"]}
        bad = []
        if c["certified"]:
            out["certified"] += 1
            sets = {k: v for k, v in sample_states(Certificate(**c), **samples).items() if len(v)}
            every = np.concatenate(list(sets.values()))  # one batched rollout per precision, split by set
            for prec, dtype in PRECISIONS.items():
                ok = iter([r["stable"] for r in simulate_unquantized(cfg, actor, c["alpha2"], every, dtype)])
                for kind, states in sets.items():
                    n_bad = sum(not next(ok) for _ in states)
                    sampled[kind][prec]["rollouts"] += len(states)
                    sampled[kind][prec]["unstable"] += n_bad
                    if n_bad:
                        bad.append({"states": kind, "precision": prec, "unstable": n_bad, "of": len(states)})
        stable = np.array([r["stable"] for r in simulate_unquantized(cfg, actor, c["alpha2"], x0)])
        inner = within(c, x0) if c["certified"] else np.zeros(len(x0), dtype=bool)
        tx = out["test_x0"]
        tx["inside"] += int(inner.sum())
        tx["inside_unstable"] += int((inner & ~stable).sum())
        tx["outside"] += int((~inner).sum())
        tx["outside_stable"] += int((~inner & stable).sum())
        out["agree"] += int((inner & stable).sum())
        if (inner & ~stable).any():
            bad.append({"states": "test x0", "precision": "float32", "unstable": int((inner & ~stable).sum()),
                        "of": int(inner.sum())})
        if bad:
            out["contradicted"].append({**where, "by": bad})
        if not c["certified"] and stable.all():
            out["conservative"].append(where)
    return out


def table_rows(certs: list[dict], alphas: list[float]) -> list[str]:
    """Table 1's certified rows (markdown): per learner, the training seeds whose loop is certified
    without and with the quantizer, and AC's Theorem-1 guarantee."""
    lines = []
    for name in dict.fromkeys(c["controller"] for c in certs if c["controller"] not in ("aqc", "ac")):
        for quantized, label in ((False, "v = u"), (True, "q(u)")):
            cells = []
            for a in alphas:
                mine = [c for c in certs if c["controller"] == name and c["quantized"] == quantized
                        and c["alpha2"] == a]
                cells.append(f"{sum(c['certified'] for c in mine)}/{len(mine)}" if mine else "")
            lines.append(f"| {name.upper()} certified, {label} | " + " | ".join(cells) + " |")
    ac = {c["alpha2"]: c for c in certs if c["controller"] == "ac"}
    if ac:
        lines.append("| AC Theorem 1 (asymptotic) | " + " | ".join(
            ("yes" if ac[a]["asymptotic"] else "no") if a in ac else "" for a in alphas) + " |")
    return lines
