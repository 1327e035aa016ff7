"""JAX transformations through :func:`qcm_jax.simulate`: the physics is data.

``jax.grad``, ``jax.jvp`` and ``jax.vmap`` with respect to any vehicle field, the road's
roughness and the design, checked against central differences and against one ordinary call
per value (independent references: no transformation involved in them).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import qcm_jax as q
from qcm_jax.types import Vehicle

SC = q.Scenario(road=q.RoadSpec(length=8.0))
K_S, B_S = q.stiffness_damping(250.0, np.array([1.2, 2.0]), np.array([0.25, 0.4]))
SEEDS = [0, 1]


def _loss(scenario, k_s=K_S, b_s=B_S, method="time"):
    m = q.simulate(scenario, k_s, b_s, SEEDS, dtype=jnp.float64, method=method)
    return jnp.sum(m.acc_rms) + 1e-3 * jnp.sum(m.fdyn_rms)


def _with(field, value):
    if field in Vehicle._fields:
        return SC._replace(vehicle=SC.vehicle._replace(**{field: value}))
    return SC._replace(road=SC.road._replace(**{field: value}))


@pytest.mark.parametrize("field, value, method", [
    ("sprung_mass", 250.0, "time"), ("tyre_stiffness", 2e5, "time"), ("k", 2.0, "time"),
    ("unsprung_mass", 40.0, "spectral"), ("sprung_mass", 250.0, "spectral")])
def test_grad_through_simulate_matches_central_differences(field, value, method):
    with jax.enable_x64(True):
        grad = jax.grad(lambda v: _loss(_with(field, v), method=method))(value)
        h = 1e-4 * abs(value)
        fd = (float(_loss(_with(field, value + h), method=method))
              - float(_loss(_with(field, value - h), method=method))) / (2 * h)
    assert np.isfinite(float(grad)) and abs(fd) > 0
    np.testing.assert_allclose(float(grad), fd, rtol=2e-5)


def test_grad_wrt_design_and_jvp_agree():
    with jax.enable_x64(True):
        k = jnp.asarray(K_S)
        g = jax.grad(lambda k: _loss(SC, k_s=k))(k)
        _, t = jax.jvp(lambda k: _loss(SC, k_s=k), (k,), (jnp.ones_like(k),))
        h = 1e-4 * K_S
        fd = [(float(_loss(SC, k_s=K_S + h * e)) - float(_loss(SC, k_s=K_S - h * e))) / (2 * h[i])
              for i, e in enumerate(np.eye(2))]
    np.testing.assert_allclose(np.asarray(g), fd, rtol=2e-5)
    np.testing.assert_allclose(float(t), float(jnp.sum(g)), rtol=1e-10)


def test_vmap_over_vehicle_spectral_equals_one_call_per_value():
    masses = np.array([220.0, 310.0])

    def metrics(m):
        sc = SC._replace(vehicle=SC.vehicle._replace(sprung_mass=m))
        return q.simulate(sc, K_S, B_S, SEEDS, method="spectral")

    batched = jax.vmap(metrics)(masses)
    for i, m in enumerate(masses):
        one = metrics(float(m))
        np.testing.assert_allclose(np.asarray(batched.acc_rms)[i], one.acc_rms, rtol=1e-6)
        np.testing.assert_allclose(np.asarray(batched.fdyn_rms)[i], one.fdyn_rms, rtol=1e-6)


@pytest.mark.slow  # ~35 s (compiling the vmapped time-domain program); the spectral one above
def test_vmap_over_vehicle_equals_one_call_per_value():
    # Equal to rounding (under vmap XLA fuses the batched arithmetic its own way, so the last
    # bit may differ; inside a plain jit the numbers are identical, tested below).
    masses = np.array([220.0, 250.0, 310.0])
    stiff = np.array([1.5e5, 2e5, 2.6e5])

    def metrics(m, kp):
        sc = SC._replace(vehicle=SC.vehicle._replace(sprung_mass=m, tyre_stiffness=kp))
        return q.simulate(sc, K_S, B_S, SEEDS)

    batched = jax.vmap(metrics)(masses, stiff)
    for i, (m, kp) in enumerate(zip(masses, stiff)):
        one = metrics(float(m), float(kp))  # the ordinary (untraced, chunked) path
        for name in ("acc_rms", "fdyn_rms", "travel_rms", "fdyn_max", "liftoff_fraction"):
            np.testing.assert_allclose(np.asarray(getattr(batched, name))[i],
                                       getattr(one, name), rtol=1e-6, err_msg=name)
        np.testing.assert_array_equal(np.asarray(batched.status)[i], one.status)
    assert not np.allclose(np.asarray(batched.acc_rms)[0], np.asarray(batched.acc_rms)[2])


def test_inside_jit_the_numbers_are_simulates_bit_for_bit():
    sc = SC._replace(vehicle=SC.vehicle._replace(sprung_mass=220.0))
    one = q.simulate(sc, K_S, B_S, SEEDS)
    for traced in (lambda k: q.simulate(sc, k, B_S, SEEDS),
                   lambda m: q.simulate(sc._replace(vehicle=sc.vehicle._replace(sprung_mass=m)),
                                        K_S, B_S, SEEDS)):
        arg = jnp.asarray(K_S, jnp.float32) if traced.__code__.co_varnames[0] == "k" else 220.0
        got = jax.jit(traced)(arg)
        for name, a, b in zip(one._fields, got, one):
            np.testing.assert_array_equal(np.asarray(a), b, err_msg=name)


def test_shape_fixing_parameters_cannot_be_traced():
    with pytest.raises(ValueError, match="speed"):
        jax.grad(lambda v: _loss(SC._replace(speed=v)))(30.0)
