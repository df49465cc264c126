"""Tests of ilc.linear.lifted against analytic answers and independent implementations."""

import numpy as np
import pytest
from scipy import signal

from ilc.linear.lifted import TimeVaryingModel, lifted_matrices, markov_lifted


def _stable(rng, n, radius):
    """A random n x n matrix with spectral radius `radius`."""
    A = rng.standard_normal((n, n))
    return A * (radius / max(abs(np.linalg.eigvals(A))))


def _invariant_model(A, B, C, N, outputs, T_a=1e-3):
    return TimeVaryingModel(
        A=np.repeat(A[None], N, axis=0),
        B=np.repeat(B[None], N, axis=0),
        C=np.repeat(C[None], N + 1, axis=0),
        outputs=outputs,
        T_a=T_a,
    )


def _msd(T_a):
    """Mass-spring-damper m x'' + c x' + k x = F, ZOH-discretised; outputs x and v."""
    m, c, k = 2.0, 3.0, 400.0
    Ac = np.array([[0.0, 1.0], [-k / m, -c / m]])
    Bc = np.array([[0.0], [1.0 / m]])
    Cc = np.eye(2)
    Ad, Bd, Cd, Dd, _ = signal.cont2discrete((Ac, Bc, Cc, np.zeros((2, 1))), T_a, method="zoh")
    return Ad, Bd[:, 0], Cd


def test_time_invariant_equals_markov_parameters():
    rng = np.random.default_rng(1)
    n, q, N = 4, 2, 80
    A, B, C = _stable(rng, n, 0.97), rng.standard_normal(n), rng.standard_normal((q, n))
    M = lifted_matrices(_invariant_model(A, B, C, N, ("x", "p")))
    ref = markov_lifted(A, B, C, N)
    for i, name in enumerate(("x", "p")):
        # Same products in a different order: rounding ~ N * n * eps ~ 1e-13 of the
        # largest entry; 1e-12 leaves a margin but catches any index/shift error (O(1)).
        scale = np.abs(ref[i]).max()
        np.testing.assert_allclose(M[name], ref[i], rtol=0, atol=1e-12 * scale)
        # the shape of the picture: lower triangular, diagonal C B (the shift)
        assert np.all(np.triu(M[name], 1) == 0)
        np.testing.assert_allclose(np.diag(M[name]), C[i] @ B, rtol=1e-14)


def test_one_state_time_varying_equals_product_formula():
    rng = np.random.default_rng(2)
    N = 25
    a = rng.uniform(-1.2, 1.2, N)
    b = rng.uniform(0.5, 2.0, N)
    c = rng.uniform(0.5, 2.0, N + 1)
    model = TimeVaryingModel(A=a[:, None, None], B=b[:, None], C=c[:, None, None],
                             outputs=("y",), T_a=0.01)
    M = lifted_matrices(model)["y"]
    expected = np.zeros((N, N))
    for k in range(N):
        for l in range(k + 1):
            # y(k+1) = c[k+1] a[k] ... a[l+1] b[l] u(l)
            expected[k, l] = c[k + 1] * np.prod(a[l + 1:k + 1]) * b[l]
    # scalar products of <= 25 factors: relative rounding ~ 25 eps
    np.testing.assert_allclose(M, expected, rtol=1e-13, atol=0)


def test_msd_lifted_matches_dlsim_impulse_response():
    T_a, N = 2e-3, 300
    Ad, Bd, Cd = _msd(T_a)
    M = lifted_matrices(_invariant_model(Ad, Bd, Cd, N, ("x", "v"), T_a))
    for l in (0, 1, 137, N - 1):
        u = np.zeros(N + 1)          # u(N) does not act on y(0..N)
        u[l] = 1.0
        _, y, _ = signal.dlsim((Ad, Bd[:, None], Cd, np.zeros((2, 1)), T_a), u)
        for i, name in enumerate(("x", "v")):
            # column l of M is y(1..N) for a unit impulse at u(l); dlsim does the same
            # recursion, so only rounding (~1e-15 of the peak) may differ
            scale = np.abs(y[:, i]).max()
            np.testing.assert_allclose(M[name][:, l], y[1:, i], rtol=0, atol=1e-12 * scale)


def test_scaled_model_scales_lifted_matrices():
    rng = np.random.default_rng(3)
    N, n = 30, 3
    model = TimeVaryingModel(
        A=np.stack([_stable(rng, n, 0.9) for _ in range(N)]),
        B=rng.standard_normal((N, n)),
        C=rng.standard_normal((N + 1, 2, n)),
        outputs=("x", "p"),
        T_a=1e-3,
    )
    # SI -> mm, bar, 1/min: y' = y*s_y, u' = u*s_u  =>  M' = M * s_y / s_u
    s_u, s_x, s_p = 60.0, 1e3, 1e-5
    M = lifted_matrices(model)
    Ms = lifted_matrices(model.scaled(s_u, {"x": s_x, "p": s_p}))
    # Scaling B and C reorders roundings inside sums with cancellation, so compare
    # relative to the largest entry (1e-13: ~ n * N * eps), not element-wise.
    for name, s_y in (("x", s_x), ("p", s_p)):
        ref = M[name] * s_y / s_u
        np.testing.assert_allclose(Ms[name], ref, rtol=0, atol=1e-13 * np.abs(ref).max())
    # outputs not named keep their scale (dividing by 2 is exact)
    np.testing.assert_array_equal(lifted_matrices(model.scaled(2.0, {}))["p"], M["p"] / 2.0)
    with pytest.raises(ValueError, match="unknown outputs \\['q'\\]"):
        model.scaled(1.0, {"q": 2.0})
    with pytest.raises(ValueError, match="input_scale=0"):
        model.scaled(0, {})


def test_model_properties_and_read_only():
    model = _invariant_model(np.eye(2), np.ones(2), np.ones((3, 2)), 5, ("x", "p", "n"))
    assert (model.N, model.n, model.q) == (5, 2, 3)
    assert model.output("p") == 1
    with pytest.raises(ValueError, match="no output named 'w'"):
        model.output("w")
    with pytest.raises(ValueError, match="read-only"):
        model.A[0, 0, 0] = 2.0


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(A=np.zeros((4, 2, 3))), r"A: expected shape \(N, n, n\)"),
        (dict(B=np.zeros((4, 3))), r"B: expected shape \(N, n\) = \(4, 2\)"),
        (dict(C=np.zeros((4, 1, 2))), r"C: expected shape \(N\+1, q, n\) = \(5, q, 2\)"),
        (dict(outputs=("x", "p")), "C has q = 1 output rows but 2 names"),
        (dict(outputs=("x",), C=np.zeros((5, 1, 2)), T_a=0.0), "T_a: must be a finite sample time > 0"),
        (dict(B=np.full((4, 2), np.nan)), "B: contains NaN"),
    ],
)
def test_model_validation(kwargs, match):
    base = dict(A=np.zeros((4, 2, 2)), B=np.zeros((4, 2)), C=np.zeros((5, 1, 2)),
                outputs=("x",), T_a=1e-3)
    base.update(kwargs)
    with pytest.raises(ValueError, match=match):
        TimeVaryingModel(**base)


def test_markov_lifted_validation():
    with pytest.raises(ValueError, match="expected A \\(n, n\\), B \\(n,\\), C \\(q, n\\)"):
        markov_lifted(np.eye(2), np.ones(3), np.ones((1, 2)), 4)
    with pytest.raises(ValueError, match="N must be an integer >= 1"):
        markov_lifted(np.eye(2), np.ones(2), np.ones((1, 2)), 0)
