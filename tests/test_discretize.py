import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
import scipy.signal

from qcm_jax.discretize import discretize, expm
from qcm_jax.vehicle import PAPER_VEHICLE, state_space, stiffness_damping


def _system(fn=1.3, xi=0.3):
    k, b = stiffness_damping(250.0, fn, xi)
    return state_space(PAPER_VEHICLE, np.array(k), np.array(b), xp=np)


def test_zoh_matches_scipy_cont2discrete():
    A, B, C, D = _system()
    ad, bd, *_ = scipy.signal.cont2discrete((A, B, C, D), 1e-3, method="zoh")
    disc = discretize(jnp.asarray(A), jnp.asarray(B), 1e-3, "zoh")
    np.testing.assert_allclose(disc.a, ad, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(disc.b0, bd, rtol=1e-12, atol=1e-14)
    assert float(jnp.abs(disc.b1).max()) == 0.0


def test_foh_exact_for_linear_input():
    # For u(t) = α + β t the exact solution is an integral we evaluate independently with
    # quadrature of expm(A(dt − τ)) B u(τ).
    A, B, _, _ = _system(2.0, 0.2)
    dt = 2e-3
    alpha, beta = 0.01, -3.0
    x0 = np.array([1e-3, -0.02, 5e-4, 0.01])
    tau = np.linspace(0.0, dt, 2001)
    integrand = np.stack(
        [scipy.linalg.expm(A * (dt - t)) @ B[:, 0] * (alpha + beta * t) for t in tau]
    )
    ref = scipy.linalg.expm(A * dt) @ x0 + scipy.integrate.simpson(integrand, x=tau, axis=0)
    disc = discretize(jnp.asarray(A), jnp.asarray(B), dt, "foh")
    got = disc.a @ x0 + disc.b0[:, 0] * alpha + disc.b1[:, 0] * (alpha + beta * dt)
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-13)


def test_batched_equals_single():
    fn = np.array([0.5, 1.0, 3.0, 9.0])
    k, b = stiffness_damping(250.0, fn, 0.4)
    A, B, _, _ = state_space(PAPER_VEHICLE, k, b, xp=np)
    batch = discretize(jnp.asarray(A), jnp.asarray(B), 1e-3)
    for i in range(4):
        one = discretize(jnp.asarray(A[i]), jnp.asarray(B[i]), 1e-3)
        for got, ref in zip(batch, one):
            np.testing.assert_array_equal(got[i], ref)


def test_bad_hold():
    A, B, _, _ = _system()
    with pytest.raises(ValueError, match="hold"):
        discretize(A, B, 1e-3, "tustin")


@pytest.mark.parametrize("scale", [1e-4, 0.05, 0.7, 3.0, 40.0])
def test_expm_matches_scipy(scale):
    # Norms from far below to far above the Taylor threshold (0 to 6 squarings).
    rng = np.random.default_rng(int(scale * 1e4))
    M = rng.normal(size=(21, 6, 6)) * scale
    got = np.asarray(expm(jnp.asarray(M)))
    ref = np.stack([scipy.linalg.expm(m) for m in M])
    err = np.linalg.norm(got - ref, ord=1, axis=(1, 2)) / np.linalg.norm(ref, ord=1, axis=(1, 2))
    # scipy's own accuracy bound grows with ‖M‖ (conditioning): allow a few hundred ulp there.
    assert err.max() < 5e-15 * max(1.0, np.abs(M).sum(1).max() ** 2)


def test_expm_edge_cases():
    eye = np.asarray(expm(jnp.zeros((3, 4, 4))))
    np.testing.assert_array_equal(eye, np.broadcast_to(np.eye(4), (3, 4, 4)))
    np.testing.assert_allclose(expm(jnp.array([[0.0, -2.0], [2.0, 0.0]])),
                               [[np.cos(2), -np.sin(2)], [np.sin(2), np.cos(2)]], rtol=1e-14)
    huge = expm(jnp.array([[1e6, 0.0], [0.0, 1.0]]))  # > MAX_SQUARINGS: NaN, not garbage
    assert np.isnan(np.asarray(huge)).all()


def test_expm_per_matrix_whatever_the_batch():
    rng = np.random.default_rng(7)
    M = jnp.asarray(rng.normal(size=(40, 6, 6)) * np.logspace(-3, 1.5, 40)[:, None, None])
    full = np.asarray(expm(M))
    for sl in (slice(0, 1), slice(3, 20), slice(39, 40), slice(5, 37)):
        np.testing.assert_array_equal(np.asarray(expm(M[sl])), full[sl])


def test_expm_derivative_matches_central_difference():
    rng = np.random.default_rng(8)
    M = jnp.asarray(rng.normal(size=(5, 5)) * 2.0)
    E = jnp.asarray(rng.normal(size=(5, 5)))
    _, tangent = jax.jvp(expm, (M,), (E,))
    h = 1e-6
    fd = (np.asarray(expm(M + h * E)) - np.asarray(expm(M - h * E))) / (2 * h)
    np.testing.assert_allclose(tangent, fd, rtol=1e-6, atol=1e-8)
    grad = jax.grad(lambda m: jnp.sum(expm(m) ** 2))(M)  # reverse mode works too
    assert np.isfinite(np.asarray(grad)).all()
