import numpy as np
import pytest
import scipy.linalg
import scipy.signal

import jax.numpy as jnp
from qcm_jax.discretize import discretize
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
