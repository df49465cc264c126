"""Tests of the norm-optimal update (ilc.update.norm_optimal) against independent solutions.

Tolerances: a Cholesky solve of H g = b is backward stable, so its relative
forward error is at most ~ cond(H) * eps (eps = 2.2e-16).  Each comparison
with the lifted solution therefore uses max(1e-8, cond * eps) and prints
the condition number; below cond ~ 4.5e7 that is the brief's 1e-8.
"""

import numpy as np
import pytest
from scipy import signal

from ilc.linear.lifted import TimeVaryingModel, lifted_matrices
from ilc.update.norm_optimal import (
    LiftedSolver,
    RiccatiSolver,
    Weights,
    delta_matrix,
    phase_weights,
)

EPS = np.finfo(float).eps


def _rel(a, b):
    return np.linalg.norm(a - b) / np.linalg.norm(b)


def _random_model(rng, N, n, radius=0.95, variation=0.02):
    """A random time-varying system: a stable A0 (spectral radius `radius`) plus
    small random variations per sample, random B and C for outputs x and p."""
    A0 = rng.standard_normal((n, n))
    A0 *= radius / max(abs(np.linalg.eigvals(A0)))
    return TimeVaryingModel(
        A=A0 + variation * rng.standard_normal((N, n, n)),
        B=rng.standard_normal((N, n)),
        C=rng.standard_normal((N + 1, 2, n)),
        outputs=("x", "p"),
        T_a=1e-3,
    )


def _msd_model(N, T_a=2e-3):
    """ZOH mass-spring-damper; outputs: position "x" and (spring + damper force)/10 as "p"."""
    m, c, k = 2.0, 3.0, 400.0
    Ac = np.array([[0.0, 1.0], [-k / m, -c / m]])
    Bc = np.array([[0.0], [1.0 / m]])
    Cc = np.array([[1.0, 0.0], [k / 10.0, 0.0 + c / 10.0]])
    Ad, Bd, Cd, _, _ = signal.cont2discrete((Ac, Bc, Cc, np.zeros((2, 1))), T_a, method="zoh")
    return TimeVaryingModel(
        A=np.repeat(Ad[None], N, axis=0),
        B=np.repeat(Bd[None, :, 0], N, axis=0),
        C=np.repeat(Cd[None], N + 1, axis=0),
        outputs=("x", "p"),
        T_a=T_a,
    )


def _hessian(Mx, Mp, w):
    D = delta_matrix(w.N)
    return Mx.T @ np.diag(w.w_x) @ Mx + Mp.T @ np.diag(w.w_p) @ Mp + w.q_u * D.T @ D


# --------------------------------------------------------------------------- phase_weights


def test_phase_weights_hard_step_is_eq_8():
    r, s = phase_weights(10, 4, 0)
    # entry i is sample i+1: samples 1, 2, 3 are before the switch at k = 4
    np.testing.assert_array_equal(r, [1, 1, 1, 0, 0, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(s, 1 - r)
    np.testing.assert_array_equal(phase_weights(5, 0, 0)[0], np.zeros(5))   # pressure throughout
    np.testing.assert_array_equal(phase_weights(5, 6, 0)[0], np.ones(5))    # position throughout


@pytest.mark.parametrize("N, k_switch, width", [(200, 80, 15), (200, 80, 16), (50, 3, 40), (1000, 999, 7.5)])
def test_phase_weights_smooth_monotone_and_complementary(N, k_switch, width):
    r, s = phase_weights(N, k_switch, width)
    assert np.all(r + s == 1.0)              # exactly, not approximately
    assert np.all(np.diff(r) <= 0) and np.all(np.diff(s) >= 0)
    assert r.min() >= 0 and r.max() <= 1
    k = np.arange(1, N + 1)
    # untouched outside the transition of `width` samples centred on k_switch - 1/2
    far = np.abs(k - (k_switch - 0.5)) >= width / 2
    np.testing.assert_array_equal(r[far], phase_weights(N, k_switch, 0)[0][far])
    # gradual: no jump larger than the raised cosine's steepest slope pi/(2 width)
    assert np.abs(np.diff(r)).max() <= np.pi / (2 * width) + 1e-12
    # symmetric about the switch: r at k_switch-1/2 - d equals s at k_switch-1/2 + d
    inside = (k_switch - 1 - np.arange(int(width)) >= 1) & (k_switch + np.arange(int(width)) <= N)
    d = np.arange(int(width))[inside]
    np.testing.assert_allclose(r[k_switch - 2 - d], s[k_switch - 1 + d], atol=1e-15)


@pytest.mark.parametrize(
    "args, match",
    [
        ((0, 1, 0), "N must be an integer >= 1, got 0"),
        ((10, 12, 0), r"k_switch must be an integer sample in 0..N\+1 = 0..11, got 12"),
        ((10, -1, 0), "k_switch must be an integer sample"),
        ((10, 2.5, 0), "k_switch must be an integer sample"),
        ((10, 5, -1.0), "width must be a finite number of samples >= 0, got -1.0"),
        ((10, 5, np.nan), "width must be a finite number"),
    ],
)
def test_phase_weights_rejects_bad_arguments(args, match):
    with pytest.raises(ValueError, match=match):
        phase_weights(*args)


# --------------------------------------------------------------------------- Weights


@pytest.mark.parametrize(
    "field, value, match",
    [
        ("q_x", -0.1, "q_x: must be >= 0, got -0.1"),
        ("q_p", np.nan, "q_p: must be >= 0"),
        ("q_u", 0.0, "q_u: must be > 0"),
        ("r", np.full(5, 2.0), r"r: entries must lie in \[0, 1\]"),
        ("s", np.ones(4), "r, s: must have the same length, got 5 and 4"),
    ],
)
def test_weights_validation_names_the_field(field, value, match):
    kw = dict(q_x=1.0, q_p=1.0, q_u=1e-3, r=np.ones(5), s=np.zeros(5))
    kw[field] = value
    with pytest.raises(ValueError, match=match):
        Weights(**kw)


def test_weights_reports_all_problems_at_once():
    with pytest.raises(ValueError, match="2 problems.*q_x.*q_u"):
        Weights(q_x=-1, q_p=1, q_u=0, r=np.ones(3), s=np.zeros(3))


def test_weights_phased_and_read_only():
    w = Weights.phased(2.0, 3.0, 1e-3, N=20, k_switch=8, width=4)
    r, s = phase_weights(20, 8, 4)
    np.testing.assert_array_equal(w.w_x, 2.0 * r)
    np.testing.assert_array_equal(w.w_p, 3.0 * s)
    assert w.N == 20
    with pytest.raises(ValueError, match="read-only"):
        w.r[0] = 0.5


# --------------------------------------------------------------------------- LiftedSolver


@pytest.fixture
def random_problem():
    rng = np.random.default_rng(7)
    N, n = 120, 3
    model = _random_model(rng, N, n)
    w = Weights.phased(1.3, 0.7, 1e-3, N, k_switch=50, width=12)
    M = lifted_matrices(model)
    e_x, e_p, u = rng.standard_normal((3, N))
    return model, M, w, e_x, e_p, u


def test_lifted_step_satisfies_normal_equations(random_problem):
    _, M, w, e_x, e_p, u = random_problem
    solver = LiftedSolver(M["x"], M["p"], w)
    g = solver.step(e_x, e_p, u)
    # gradient of J at g, from the cost written out with explicit Q matrices (eq. 11)
    D = delta_matrix(w.N)
    grad = -2 * (M["x"].T @ np.diag(w.w_x) @ (e_x - M["x"] @ g)
                 + M["p"].T @ np.diag(w.w_p) @ (e_p - M["p"] @ g)
                 - w.q_u * D.T @ D @ (u + g))
    scale = np.linalg.norm(2 * (M["x"].T @ np.diag(w.w_x) @ e_x))
    # backward stability: the residual is ~ N * eps of the terms, whatever cond(H) is
    assert np.linalg.norm(grad) <= 1e-12 * scale
    # and it is a minimum: random perturbations only increase J
    rng = np.random.default_rng(0)
    J0 = solver.cost(e_x, e_p, u, g)
    for _ in range(5):
        assert solver.cost(e_x, e_p, u, g + 1e-3 * rng.standard_normal(w.N)) > J0


def test_lifted_step_equals_stacked_least_squares(random_problem):
    _, M, w, e_x, e_p, u = random_problem
    solver = LiftedSolver(M["x"], M["p"], w)
    g = solver.step(e_x, e_p, u)
    # J = || [sqrt(Qx) Mx; sqrt(Qp) Mp; sqrt(q_u) MD] g - [sqrt(Qx) e_x; sqrt(Qp) e_p; -sqrt(q_u) MD u] ||^2
    D = delta_matrix(w.N)
    A = np.vstack([np.sqrt(w.w_x)[:, None] * M["x"], np.sqrt(w.w_p)[:, None] * M["p"], np.sqrt(w.q_u) * D])
    b = np.concatenate([np.sqrt(w.w_x) * e_x, np.sqrt(w.w_p) * e_p, -np.sqrt(w.q_u) * D @ u])
    g_ls = np.linalg.lstsq(A, b, rcond=None)[0]
    cond = solver.condition_number
    tol = max(1e-8, cond * EPS)
    assert _rel(g, g_ls) <= tol, f"cond(H) = {cond:.3g}"
    # eq. (13)/(14) literally, with the explicit inverse, as a third opinion
    H = _hessian(M["x"], M["p"], w)
    Hi = np.linalg.inv(H)
    M1, M2, M3 = Hi @ M["x"].T @ np.diag(w.w_x), Hi @ M["p"].T @ np.diag(w.w_p), Hi @ D.T * w.q_u
    assert _rel(g, M1 @ e_x + M2 @ e_p - M3 @ D @ u) <= tol, f"cond(H) = {cond:.3g}"


@pytest.mark.parametrize("N", [60, 700])   # 700: more than one 512-row block of the norm
def test_condition_number_estimate(N):
    rng = np.random.default_rng(N)
    Mx = np.tril(rng.standard_normal((N, N))) + 5 * np.eye(N)
    Mp = np.tril(rng.standard_normal((N, N))) + 5 * np.eye(N)
    w = Weights.phased(1.0, 2.0, 1e-3, N, N // 3, 20)
    solver = LiftedSolver(Mx, Mp, w)
    exact = np.linalg.cond(_hessian(Mx, Mp, w), 1)
    # dpocon: exact ||H||_1 times a lower-bound estimate of ||H^-1||_1, in
    # practice within a factor of 3 (Higham 2002, ch. 15); above exact means a wrong norm
    assert exact / 3 <= solver.condition_number <= exact * (1 + 1e-10), (solver.condition_number, exact)


@pytest.mark.parametrize("tile", [7, 64, 1024])
@pytest.mark.parametrize("lower", [True, False])
def test_H_in_tiles_is_the_dense_product(tile, lower):
    """H is formed in tiles (dsyrk segfaults at N = 16000): the same upper triangle as
    Mx^T Qx Mx + Mp^T Qp Mp written out densely, whatever the tile, for triangular
    lifted matrices and full ones, with the zero phase weights of a hard switch."""
    from ilc.update.norm_optimal import _gram_upper

    rng = np.random.default_rng(tile)
    N = 150
    Mx, Mp = rng.standard_normal((2, N, N))
    if lower:
        Mx, Mp = np.tril(Mx), np.tril(Mp)
    r, s = phase_weights(N, 61)                  # r = 0 after the switch, s = 0 before it
    w_x, w_p = 1.3 * r, 0.7 * s
    dense = Mx.T @ (w_x[:, None] * Mx) + Mp.T @ (w_p[:, None] * Mp)
    H = _gram_upper(((Mx, w_x), (Mp, w_p)), N, tile=tile)
    # the same sums of products in another order: rounding of N terms of size |M|^2 |w|
    scale = N * EPS * (np.abs(Mx).T @ (w_x[:, None] * np.abs(Mx)) + np.abs(Mp).T @ (w_p[:, None] * np.abs(Mp)))
    assert np.all(np.abs(np.triu(H) - np.triu(dense)) <= scale + 1e-300)


@pytest.mark.parametrize("tile", [5, 64, 1024])
def test_cholesky_in_tiles_is_lapacks(tile):
    """The tiled factor (dpotrf segfaults at N = 16000) equals LAPACK's on the whole matrix."""
    import scipy.linalg

    from ilc.update.norm_optimal import _cho_factor_upper

    rng = np.random.default_rng(tile)
    N = 131
    A = rng.standard_normal((N, N))
    H = A.T @ A + N * np.eye(N)
    U = np.triu(_cho_factor_upper(np.array(np.triu(H) + np.tril(rng.standard_normal((N, N)), -1),
                                            order="F"), tile=tile))     # the lower triangle is never read
    ref = scipy.linalg.cholesky(H, lower=False)
    # both are backward stable factors of a well-conditioned H (cond < 10): rounding only
    np.testing.assert_allclose(U, ref, rtol=0, atol=1e-13 * np.abs(ref).max())
    np.testing.assert_allclose(U.T @ U, H, rtol=0, atol=1e-12 * np.abs(H).max())


def test_lifted_solver_in_many_tiles_is_the_same_solver(random_problem, monkeypatch):
    """The whole lifted path in 37-sample tiles (as N = 16000 runs in 1024-sample ones)."""
    from ilc.update import norm_optimal as update

    _, M, w, e_x, e_p, u = random_problem
    one = LiftedSolver(M["x"], M["p"], w)
    monkeypatch.setattr(update, "_TILE", 37)
    many = LiftedSolver(M["x"], M["p"], w)
    g1, g2 = one.step(e_x, e_p, u), many.step(e_x, e_p, u)
    assert _rel(g2, g1) <= max(1e-8, one.condition_number * EPS)
    assert many.condition_number == pytest.approx(one.condition_number, rel=1e-6)


def test_lifted_memory_is_refused_before_anything_is_allocated(monkeypatch):
    """At N = 60 000 the lifted matrices need 3 x 26.8 GiB and tiles: refused up front, with the way out."""
    from ilc.update import norm_optimal as update
    from ilc.errors import LearningError

    problem = update.lifted_memory_problem(60_000, available=23 * 1024 ** 3)
    assert problem.startswith("the lifted matrices at N = 60000 samples need about 81.4 GiB")
    assert "26.8 GiB each), but 23.0 GiB of memory is available; use solver: riccati" in problem
    assert update.lifted_memory_problem(4000, available=23 * 1024 ** 3) is None
    # a model with N = 60 000 samples costs kilobytes; its lifted matrices would not
    N = 60_000
    model = TimeVaryingModel(A=np.full((N, 1, 1), 0.5), B=np.ones((N, 1)), C=np.ones((N + 1, 2, 1)),
                             outputs=("x", "p"), T_a=1e-3)
    from ilc import memory

    monkeypatch.setattr(memory, "available_memory", lambda: 8 * 1024 ** 3)
    monkeypatch.setattr(update, "lifted_matrices", lambda m: pytest.fail("allocated N x N"))
    w = Weights.phased(1.0, 1.0, 1e-3, N, N // 2)
    with pytest.raises(LearningError, match="the lifted solver: the lifted matrices at N = 60000 "
                                            r"samples need about 81\.4 GiB .* 8\.0 GiB of memory is available"):
        LiftedSolver.from_model(model, w)


def test_predicted_errors_and_cost(random_problem):
    _, M, w, e_x, e_p, u = random_problem
    solver = LiftedSolver(M["x"], M["p"], w)
    g = solver.step(e_x, e_p, u)
    pred = solver.predicted_errors(e_x, e_p, g)
    np.testing.assert_allclose(pred.e_x, e_x - M["x"] @ g, rtol=1e-15, atol=0)
    D = delta_matrix(w.N)
    J = (pred.e_x @ np.diag(w.w_x) @ pred.e_x + pred.e_p @ np.diag(w.w_p) @ pred.e_p
         + w.q_u * (D @ (u + g)) @ (D @ (u + g)))
    assert solver.cost(e_x, e_p, u, g) == pytest.approx(J, rel=1e-12)
    np.testing.assert_allclose(solver.update(e_x, e_p, u, 0.5), u + 0.5 * g, rtol=1e-15)
    for bad in (0.0, 1.5, float("nan")):     # eq. 10's gain is the caller's, checked where it is used
        with pytest.raises(ValueError, match="update: eta must satisfy 0 < eta <= 1"):
            solver.update(e_x, e_p, u, bad)


def test_lifted_from_model_uses_the_named_outputs(random_problem):
    model, M, w, e_x, e_p, u = random_problem
    # swapped names: the solver must pick rows by name, not by position
    g = LiftedSolver.from_model(model, w, outputs=("p", "x")).step(e_x, e_p, u)
    np.testing.assert_array_equal(g, LiftedSolver(M["p"], M["x"], w).step(e_x, e_p, u))
    with pytest.raises(ValueError, match="no output named 'n'"):
        LiftedSolver.from_model(model, w, outputs=("x", "n"))


def test_lifted_solver_rejects_wrong_shapes(random_problem):
    _, M, w, e_x, e_p, u = random_problem
    with pytest.raises(ValueError, match=r"Mp must be \(N, N\) = \(120, 120\)"):
        LiftedSolver(M["x"], M["p"][:-1, :-1], w)
    solver = LiftedSolver(M["x"], M["p"], w)
    with pytest.raises(ValueError, match=r"e_p must have shape \(N,\) = \(120,\)"):
        solver.step(e_x, e_p[:-1], u)
    with pytest.raises(ValueError, match="u contains NaN"):
        solver.step(e_x, e_p, np.full_like(u, np.nan))


# --------------------------------------------------------------------------- learning on an exact model


def _learn(solver_cls, eta, q_u, trials):
    """Run ILC on a 'plant' that is exactly y = M u + y0 (the MSD's lifted model).

    Returns the per-trial weighted error norms, costs and the error vectors."""
    N = 250
    model = _msd_model(N)
    M = lifted_matrices(model)
    w = Weights.phased(1.0, 1.0, q_u, N, k_switch=150, width=20)
    # a reachable, smooth reference: the response to a smooth input, plus y0
    t = np.arange(N) * model.T_a
    u_ref = 50.0 * np.sin(np.pi * t / t[-1]) ** 2
    rng = np.random.default_rng(3)
    y0 = {o: 1e-3 * rng.standard_normal(N) for o in ("x", "p")}
    w_ref = {o: M[o] @ u_ref + y0[o] for o in ("x", "p")}
    solver = (LiftedSolver(M["x"], M["p"], w) if solver_cls is LiftedSolver
              else RiccatiSolver(model, w))
    u = np.zeros(N)
    errs, costs, es = [], [], []
    for _ in range(trials):
        e = {o: w_ref[o] - (M[o] @ u + y0[o]) for o in ("x", "p")}
        es.append(np.concatenate([e["x"], e["p"]]))
        errs.append(np.sqrt(w.w_x @ e["x"] ** 2 + w.w_p @ e["p"] ** 2))
        costs.append(solver.cost(e["x"], e["p"], u, np.zeros(N)))
        u = solver.update(e["x"], e["p"], u, eta)
    return np.array(errs), np.array(costs), es


@pytest.mark.parametrize("solver_cls", [LiftedSolver, RiccatiSolver])
def test_exact_model_eta_1_converges(solver_cls):
    errs, costs, _ = _learn(solver_cls, eta=1.0, q_u=1e-12, trials=4)
    # With an exact model and eta = 1 the first step reaches the minimiser of
    # J(u_{j+1}); with q_u = 1e-12 its error is tiny (the reference is reachable).
    assert errs[1] < 1e-6 * errs[0], errs / errs[0]
    assert np.all(errs[1:] < 1e-6 * errs[0])
    # cost non-increasing; the relative slack is rounding only
    assert np.all(np.diff(costs) <= 1e-12 * costs[0]), costs


@pytest.mark.parametrize("solver_cls", [LiftedSolver, RiccatiSolver])
def test_exact_model_eta_below_1_contracts_by_1_minus_eta(solver_cls):
    eta = 0.4
    errs, costs, es = _learn(solver_cls, eta=eta, q_u=1e-4, trials=8)
    assert np.all(np.diff(costs) < 0), costs
    # exact model: g_j = u* - u_j, so u_{j+1} - u* = (1 - eta)(u_j - u*) and the
    # error's distance to its limit e* contracts by exactly (1 - eta) per trial
    _, _, es_star = _learn(solver_cls, eta=1.0, q_u=1e-4, trials=2)
    e_star = es_star[1]
    dist = np.array([np.linalg.norm(e - e_star) for e in es])
    # rounding of e* (cond ~ 1e6 here, times eps) is ~1e-9 of dist[0]; dist[7] is
    # 0.6^7 ~ 3e-2 of it, so 1e-5 on the ratio is safe and still tight
    np.testing.assert_allclose(dist[1:] / dist[:-1], 1 - eta, rtol=1e-5)
    # and the raw error (e* is small, q_u small) roughly contracts by (1 - eta) too
    ratios = errs[1:4] / errs[:3]
    np.testing.assert_allclose(ratios, 1 - eta, rtol=0.05)


# --------------------------------------------------------------------------- RiccatiSolver


def _riccati_cases():
    rng = np.random.default_rng(2024)
    cases = []
    for i in range(12):
        n = int(rng.integers(2, 7))
        N = int(rng.integers(50, 401))
        q_u = float(10 ** rng.uniform(-6, -2))
        radius = float(rng.choice([0.8, 0.95, 0.99]))
        cases.append(pytest.param(i, n, N, q_u, radius, id=f"n{n}-N{N}-qu{q_u:.0e}-rho{radius}"))
    # the corners of the brief's ranges
    cases += [pytest.param(100, 2, 50, 1e-2, 0.99, id="corner-small"),
              pytest.param(101, 6, 400, 1e-6, 0.99, id="corner-ill")]
    return cases


@pytest.mark.parametrize("seed, n, N, q_u, radius", _riccati_cases())
def test_riccati_equals_lifted(seed, n, N, q_u, radius):
    rng = np.random.default_rng(seed)
    model = _random_model(rng, N, n, radius)
    k_sw = int(rng.integers(1, N))
    w = Weights.phased(float(rng.uniform(0.1, 2)), float(rng.uniform(0.1, 2)), q_u, 
                       N, k_sw, float(rng.uniform(1, 30)))
    M = lifted_matrices(model)
    lifted = LiftedSolver(M["x"], M["p"], w)
    riccati = RiccatiSolver(model, w)
    e_x, e_p, u = rng.standard_normal((3, N))
    g_l, g_r = lifted.step(e_x, e_p, u), riccati.step(e_x, e_p, u)
    cond = lifted.condition_number
    # 1e-8 as briefed; where cond(H) * eps exceeds it (cond > 4.5e7) the lifted
    # solution itself is only good to ~cond * eps (observed: 1e-3..1e-2 of it)
    tol = max(1e-8, cond * EPS)
    assert _rel(g_r, g_l) <= tol, f"cond(H) = {cond:.3g}, tol = {tol:.1e}"
    # the rest of the interface agrees too
    assert riccati.cost(e_x, e_p, u, g_r) == pytest.approx(lifted.cost(e_x, e_p, u, g_r), rel=1e-12)
    pr, pl = riccati.predicted_errors(e_x, e_p, g_r), lifted.predicted_errors(e_x, e_p, g_r)
    # simulation vs matrix product of the same g: rounding only (1e-12 of the scale)
    np.testing.assert_allclose(pr.e_p, pl.e_p, rtol=0, atol=1e-12 * np.abs(pl.e_p).max())
    np.testing.assert_allclose(riccati.update(e_x, e_p, u), u + g_r, rtol=0, atol=0)


def test_riccati_is_the_accurate_one_when_ill_conditioned():
    """At cond(H) ~ 1e10 the two solvers differ by ~1e-9; a long-double refined
    reference shows the error is the lifted solver's (its H is formed in double)."""
    if np.finfo(np.longdouble).eps > 1e-18:
        pytest.skip("needs an extended-precision long double (x86)")
    import scipy.linalg

    rng = np.random.default_rng(11)
    N, n, q_u = 300, 3, 1e-6
    model = _random_model(rng, N, n, 0.99)
    w = Weights.phased(1.0, 1.0, q_u, N, 100, 10.0)
    LD = np.longdouble
    A, B, C = model.A.astype(LD), model.B.astype(LD), model.C.astype(LD)
    Mx, Mp, Z = np.zeros((N, N), LD), np.zeros((N, N), LD), np.zeros((n, N), LD)
    for k in range(N):
        Z[:, :k] = A[k] @ Z[:, :k]
        Z[:, k] = B[k]
        Y = C[k + 1] @ Z[:, : k + 1]
        Mx[k, : k + 1], Mp[k, : k + 1] = Y[0], Y[1]
    D = delta_matrix(N).astype(LD)
    wx, wp = w.w_x.astype(LD), w.w_p.astype(LD)
    H = Mx.T @ (wx[:, None] * Mx) + Mp.T @ (wp[:, None] * Mp) + LD(q_u) * D.T @ D
    e_x, e_p, u = rng.standard_normal((3, N))
    b = Mx.T @ (wx * e_x) + Mp.T @ (wp * e_p) - LD(q_u) * (D.T @ (D @ u.astype(LD)))
    chol = scipy.linalg.cho_factor(H.astype(float))
    g = scipy.linalg.cho_solve(chol, b.astype(float)).astype(LD)
    for _ in range(10):       # iterative refinement with long-double residuals
        g = g + scipy.linalg.cho_solve(chol, (b - H @ g).astype(float)).astype(LD)
    g_ref = g.astype(float)

    M = lifted_matrices(model)
    lifted = LiftedSolver(M["x"], M["p"], w)
    err_l = _rel(lifted.step(e_x, e_p, u), g_ref)
    err_r = _rel(RiccatiSolver(model, w).step(e_x, e_p, u), g_ref)
    cond = lifted.condition_number
    assert cond > 1e9, cond
    # observed: lifted 2.1e-9 (H in tiles of matmul; 4.1e-9 with one dsyrk), Riccati 3.0e-10
    assert err_r < 1e-9 and err_r < err_l / 5, (cond, err_l, err_r)


def test_riccati_rejects_mismatched_weights_and_outputs():
    rng = np.random.default_rng(0)
    model = _random_model(rng, 20, 2)
    with pytest.raises(ValueError, match="weights are for N = 19 samples, the model has N = 20"):
        RiccatiSolver(model, Weights.phased(1, 1, 1e-3, 19, 5))
    with pytest.raises(ValueError, match="no output named 'pressure'"):
        RiccatiSolver(model, Weights.phased(1, 1, 1e-3, 20, 5), outputs=("x", "pressure"))


@pytest.mark.slow
def test_riccati_runs_at_N_100000():
    # memory / time sanity only (no timing assertion; timings live in bench/)
    rng = np.random.default_rng(1)
    N, n = 100_000, 7
    model = _random_model(rng, N, n, radius=0.99, variation=0.01)
    w = Weights.phased(1.0, 1.0, 1e-3, N, N // 2, 200)
    solver = RiccatiSolver(model, w)
    e_x, e_p, u = rng.standard_normal((3, N))
    g = solver.step(e_x, e_p, u)
    assert g.shape == (N,) and np.all(np.isfinite(g))
    # it is a descent step on the cost
    assert solver.cost(e_x, e_p, u, g) < solver.cost(e_x, e_p, u, np.zeros(N))


def test_compiled_riccati_equals_the_python_recursion():
    """ilc/plant/kernel/riccati.c runs the same recursions in the same order: equal to rounding."""
    from ilc.update.norm_optimal import RiccatiSolver

    rng = np.random.default_rng(5)
    N, n = 300, 5
    A = np.array([np.eye(n) * 0.9 + 0.05 * rng.standard_normal((n, n)) for _ in range(N)])
    model = TimeVaryingModel(A=A, B=rng.standard_normal((N, n)), C=rng.standard_normal((N + 1, 2, n)),
                             outputs=("x", "p"), T_a=1e-3)
    w = Weights.phased(1.0, 0.1, 1e-4, N, N // 2, 10)
    e_x, e_p, u = rng.standard_normal((3, N))
    fast, ref = RiccatiSolver(model, w), RiccatiSolver(model, w, compiled=False)
    assert fast._lib is not None and ref._lib is None
    g_f, g_r = fast.step(e_x, e_p, u), ref.step(e_x, e_p, u)
    # same operations, but C sums in a different order than numpy's matmul: rounding only
    np.testing.assert_allclose(g_f, g_r, rtol=0, atol=1e-10 * np.abs(g_r).max())


def test_compiled_predicted_errors_equal_the_python_simulation_and_the_lifted_matrix():
    """ilc_ltv_outputs (riccati.c) simulates e - M g as the Python loop does, and as the lifted M (column by column)."""
    from ilc.update.norm_optimal import RiccatiSolver

    rng = np.random.default_rng(7)
    N, n = 200, 4
    A = np.array([np.eye(n) * 0.9 + 0.05 * rng.standard_normal((n, n)) for _ in range(N)])
    model = TimeVaryingModel(A=A, B=rng.standard_normal((N, n)), C=rng.standard_normal((N + 1, 3, n)),
                             outputs=("v", "x", "p"), T_a=1e-3)
    w = Weights.phased(1.0, 0.1, 1e-4, N, N // 2, 10)
    e_x, e_p, g = rng.standard_normal((3, N))
    fast, ref = RiccatiSolver(model, w), RiccatiSolver(model, w, compiled=False)
    assert fast._lib is not None and ref._lib is None
    pf, pr = fast.predicted_errors(e_x, e_p, g), ref.predicted_errors(e_x, e_p, g)
    np.testing.assert_allclose(pf.e_x, pr.e_x, rtol=0, atol=1e-11 * np.abs(pr.e_x).max())
    np.testing.assert_allclose(pf.e_p, pr.e_p, rtol=0, atol=1e-11 * np.abs(pr.e_p).max())
    # an independent answer: y(k+1) = C(k+1) sum_{i<=k} Phi(k, i+1) B(i) g(i), the lifted matrix's columns
    dy = np.zeros((N, 3))
    for i in range(N):
        z = B_i = model.B[i] * g[i]
        for k in range(i, N):
            if k > i:
                z = A[k] @ z
            dy[k] += model.C[k + 1] @ z
        del B_i
    np.testing.assert_allclose(e_x - pf.e_x, dy[:, 1], rtol=0, atol=1e-10 * np.abs(dy).max())
    np.testing.assert_allclose(e_p - pf.e_p, dy[:, 2], rtol=0, atol=1e-10 * np.abs(dy).max())
