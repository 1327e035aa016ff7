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

from _compiles import counting_compilations
from _jax_compat import enable_x64

SC = q.Scenario(road=q.RoadSpec(length=8.0))
K_S, B_S = q.stiffness_damping(250.0, np.array([1.2, 2.0]), np.array([0.25, 0.4]))
SEEDS = [0, 1]


def _loss(scenario, k_s=K_S, b_s=B_S, method="time"):
    m = q.simulate(scenario, k_s, b_s, SEEDS, dtype=jnp.float64, method=method)
    return jnp.sum(m.acc_rms) + 1e-3 * jnp.sum(m.fdyn_rms)


def _with(scenario, params):
    """``scenario`` with the vehicle fields and road settings named in ``params``."""
    vehicle = {k: v for k, v in params.items() if k in Vehicle._fields}
    road = {k: v for k, v in params.items() if k in q.RoadSpec._fields}
    return scenario._replace(vehicle=scenario.vehicle._replace(**vehicle),
                             road=scenario.road._replace(**road))


def _loss_of(params, method="time"):
    """The loss as a function of a dict of parameters: vehicle fields, road K, and k_s."""
    params = dict(params)
    k_s = params.pop("k_s", K_S)
    return _loss(_with(SC, params), k_s=k_s, method=method)


def _check_against_central_differences(params, grad, method):
    for name, value in params.items():
        for i in np.ndindex(np.shape(value)):  # every component of k_s, one at a time
            step = np.zeros(np.shape(value))
            step[i] = 1e-4 * abs(np.asarray(value)[i])

            def at(sign):
                moved = {**params, name: np.asarray(value) + sign * step if step.ndim else
                         float(value + sign * step)}
                return float(_loss_of(moved, method))

            fd = (at(1) - at(-1)) / (2 * step[i])
            got = float(np.asarray(grad[name])[i])
            assert np.isfinite(got) and abs(fd) > 0, (name, i)
            np.testing.assert_allclose(got, fd, rtol=2e-5, err_msg=f"{name}{list(i)}")


TIME_PARAMS = {"sprung_mass": 250.0, "tyre_stiffness": 2e5, "tyre_damping": 300.0, "k": 2.0,
               "k_s": K_S}
SPECTRAL_PARAMS = {"unsprung_mass": 40.0, "sprung_mass": 250.0, "tyre_damping": 300.0,
                   "k_s": K_S}


def _jvp_equals_grad_along(params, grad, method) -> None:
    """Forward mode (one jvp along a mixed direction) against reverse mode (grad · direction)."""
    tangent = {name: np.linspace(1.0, -2.0, np.size(v)).reshape(np.shape(v))
               for name, v in params.items()}
    with enable_x64(True):
        _, forward = jax.jit(lambda p, t: jax.jvp(lambda p: _loss_of(p, method), (p,), (t,)))(
            params, tangent)
    reverse = sum(float(np.sum(np.asarray(grad[n]) * tangent[n])) for n in params)
    np.testing.assert_allclose(float(forward), reverse, rtol=1e-10)


def _grad(params, method):
    with enable_x64(True):
        return jax.jit(jax.grad(lambda p: _loss_of(p, method)))(params)


def test_grad_through_simulate_wrt_the_road_matches_central_differences():
    # Through the time-domain kernel (the native kernel's jvp rule, transposed); the road's
    # K does not enter the matrix exponentials, whose derivative program alone takes ~18 s to
    # compile (tested on its own in tests/test_discretize.py, and with the kernel below).
    params = {"k": 2.0}
    _check_against_central_differences(params, _grad(params, "time"), "time")


@pytest.mark.slow  # ~45 s: compiling the reverse- and forward-mode programs through expm
def test_grad_and_jvp_through_simulate_match_central_differences():
    # One compiled reverse-mode program for every parameter at once (the physics is data:
    # tracing a mass, the tyre, the road's K or the design is the same program), each
    # derivative against central differences of ordinary calls; forward mode against it.
    grad = _grad(TIME_PARAMS, "time")
    _check_against_central_differences(TIME_PARAMS, grad, "time")
    _jvp_equals_grad_along(TIME_PARAMS, grad, "time")


def test_grad_and_jvp_through_the_spectral_method():
    grad = _grad(SPECTRAL_PARAMS, "spectral")
    _check_against_central_differences(SPECTRAL_PARAMS, grad, "spectral")
    _jvp_equals_grad_along(SPECTRAL_PARAMS, grad, "spectral")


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
    # The design and a mass traced in one jit: both give simulate's own numbers exactly.
    sc = SC._replace(vehicle=SC.vehicle._replace(sprung_mass=220.0))
    one = q.simulate(sc, K_S, B_S, SEEDS)
    got = jax.jit(lambda k, m: q.simulate(sc._replace(vehicle=sc.vehicle._replace(
        sprung_mass=m)), k, B_S, SEEDS))(jnp.asarray(K_S, jnp.float32), 220.0)
    for name, a, b in zip(one._fields, got, one):
        np.testing.assert_array_equal(np.asarray(a), b, err_msg=name)


def test_a_transformation_without_jit_compiles_once_and_new_values_compile_nothing():
    # jax.grad / jax.vmap called directly (no jit of the caller's): simulate runs as one
    # compiled program, not operation by operation (~350 compilations and ~18 s for the
    # first grad of a mass, ~3 s each after, when it did), so new values of a mass, the tyre
    # or the road's K reuse it.
    def loss(m, kp, k):
        sc = SC._replace(vehicle=SC.vehicle._replace(sprung_mass=m, tyre_stiffness=kp),
                         road=SC.road._replace(k=k))
        return jnp.sum(q.simulate(sc, K_S, B_S, SEEDS).acc_rms)

    grad = jax.grad(loss, argnums=(0, 1, 2))
    first = grad(250.0, 2e5, 2.0)
    with counting_compilations() as compiles:
        again = grad(260.0, 2.1e5, 2.5)
    assert compiles == []
    batched = jax.vmap(loss)(jnp.array([260.0, 250.0]), jnp.array([2.1e5, 2e5]),
                             jnp.array([2.5, 2.0]))
    with counting_compilations() as compiles:
        jax.vmap(loss)(jnp.array([230.0, 240.0]), jnp.array([1.9e5, 2e5]),
                       jnp.array([2.0, 3.0]))
    assert compiles == []
    # The derivative with respect to the mass against central differences of ordinary calls.
    fd = (float(loss(251.0, 2e5, 2.0)) - float(loss(249.0, 2e5, 2.0))) / 2.0
    np.testing.assert_allclose(float(first[0]), fd, rtol=1e-2)
    assert not np.allclose(np.asarray(first), np.asarray(again))
    np.testing.assert_allclose(np.asarray(batched), [float(loss(260.0, 2.1e5, 2.5)),
                                                     float(loss(250.0, 2e5, 2.0))], rtol=1e-6)


def test_a_transformation_too_big_for_memory_is_refused_before_it_starts():
    # Under a transformation every road is held at once: 10⁶ roads of the paper's 8,334
    # samples would be ~33 GB. Refused by size, naming what, before anything is allocated.
    with pytest.raises(ValueError, match="road"):
        jax.grad(lambda m: q.simulate(q.Scenario(vehicle=q.Vehicle(sprung_mass=m)), [9870.0],
                                      [628.0], seeds=range(10**6)).acc_rms.mean())(250.0)


def test_a_derivative_too_big_for_memory_is_refused_before_it_starts():
    # Reverse mode holds a few bytes per simulation and step (limits.GRAD_BYTES_PER_STEP):
    # 10⁷ designs on the paper's road would be hundreds of GB. Refused naming it, in either
    # mode, before anything is computed.
    k_s = jnp.full(10**7, 9870.0)

    def loss(k):
        return q.simulate(q.Scenario(), k, jnp.full(10**7, 628.0)).acc_rms.sum()

    with pytest.raises(ValueError, match="reverse-mode .* 10,000,000 simulations of 8,334 "):
        jax.grad(loss)(k_s)
    with pytest.raises(ValueError, match="forward-mode"):
        jax.jvp(loss, (k_s,), (k_s,))


def test_traced_seeds_are_refused_with_a_message_that_says_why():
    # The seeds pick roads made before the simulation: vmap or jit over them is a user's
    # mistake to be told plainly, not JAX's TracerArrayConversionError.
    def acc(seeds):
        return q.simulate(SC, K_S, B_S, seeds=seeds).acc_rms

    with pytest.raises(ValueError, match="seeds: the road seeds pick the roads"):
        jax.vmap(acc)(jnp.arange(2))
    with pytest.raises(ValueError, match="seeds=range"):
        jax.jit(acc)(jnp.arange(2))


def test_shape_fixing_parameters_cannot_be_traced():
    with pytest.raises(ValueError, match="speed"):
        jax.grad(lambda v: _loss(SC._replace(speed=v)))(30.0)


def test_a_vmapped_derivative_is_sized_with_all_its_members(monkeypatch):
    # jax.vmap runs all its members at once, so the size checks count them all (they saw one
    # member): 400 masses × 2 designs × 2 roads of 268 steps under jax.grad need ~1.6 MiB of
    # derivative, one member ~4 kB; with 1 MB allowed, refused before anything runs, whether
    # the vmap is outside the grad or inside it.
    from qcm_jax import limits

    monkeypatch.setattr(limits, "memory_limit", lambda: 2.0**20)

    def loss(m):
        sc = SC._replace(vehicle=SC.vehicle._replace(sprung_mass=m))
        return q.simulate(sc, K_S, B_S, SEEDS).acc_rms.sum()

    masses = jnp.full(400, 250.0)
    with pytest.raises(ValueError, match="reverse-mode .* 1,600 simulations of 268 steps"):
        jax.vmap(jax.grad(loss))(masses)
    with pytest.raises(ValueError, match="reverse-mode .* 1,600 simulations"):
        jax.grad(lambda ms: jax.vmap(loss)(ms).sum())(masses)
    # jax.jacfwd carries 400 tangent directions of all 1,600 simulations
    with pytest.raises(ValueError, match=" 640,000 simulations"):
        jax.jacfwd(jax.vmap(loss))(masses)
