"""The kernel's pure functions (:mod:`qcm_jax.kernel`): the derivative's blocked scan.

The jvp rule of the native kernel runs the ``lax.scan`` loop in checkpointed blocks that read
each step's road columns as they go (``block > 0``); the plain loop reads a ``(T, n_lanes)``
copy of the lanes' roads. Both must give the same statistics bit for bit, whatever the number
of steps against the block, the lead-in and the tyre damper; and the blocked one's reverse-mode
derivative must keep little per step (the point of the blocks).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from _jax_compat import enable_x64
from qcm_jax import kernel
from qcm_jax import road as road_lib
from qcm_jax.types import Vehicle
from qcm_jax.vehicle import stiffness_damping

DT = 1e-3


def _lanes(tyre_damping: float, n_lanes: int = 16):
    k_s, b_s = stiffness_damping(250.0, np.linspace(1.0, 3.5, n_lanes),
                                 np.linspace(0.1, 0.8, n_lanes))
    vehicle = kernel._lanes_vehicle(Vehicle(tyre_damping=tyre_damping), (n_lanes,), np.float32)
    coef = kernel._coefficients(vehicle, jnp.asarray(k_s, jnp.float32),
                                jnp.asarray(b_s, jnp.float32), DT, hold="foh",
                                comfort="unweighted", dtype=np.float32)
    return coef, vehicle.static_force


@pytest.mark.parametrize("tyre_damping", [0.0, 300.0])
@pytest.mark.parametrize("n_t, n_settle, n_valid, block", [(1000, 37, 990, 128), (257, 0, 257, 7),
                                                            (128, 0, 100, 128)])
def test_blocked_scan_equals_the_plain_scan_bit_for_bit(tyre_damping, n_t, n_settle, n_valid,
                                                        block):
    coef, f_static = _lanes(tyre_damping)
    roads = jnp.asarray(road_lib.road_samples(road_lib.RoadSpec(length=40.0), [0, 1, 2], 30.0,
                                              DT)[:, :n_t], jnp.float32)
    road_of = jnp.asarray(np.arange(16) % 3, jnp.int32)
    sizes = jnp.array([n_settle, n_valid], jnp.int32)
    damper = kernel._c_masks("unweighted")[1]
    plain = kernel._scan_statistics(coef, f_static, roads, road_of, sizes, damper_mask=damper)
    blocked = kernel._scan_statistics(coef, f_static, roads, road_of, sizes,
                                      damper_mask=damper, block=block)
    for a, b in zip(jax.tree.leaves(plain), jax.tree.leaves(blocked)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_the_blocked_derivative_keeps_a_few_bytes_a_step():
    # The compiled reverse-mode program of 256 lanes × 4,096 steps: XLA's own accounting of
    # its temporaries, 0.74 MB with the blocks, 12.6 MB for the plain scan (block = 0: every
    # step's values kept), against a bound of 4 B a lane and step.
    coef, f_static = _lanes(0.0, n_lanes=256)
    roads = jnp.zeros((2, 4096), jnp.float32) + jnp.sin(jnp.arange(4096) * 0.01) * 1e-2
    road_of = jnp.asarray(np.arange(256) % 2, jnp.int32)
    sizes = jnp.array([0, 4096], jnp.int32)

    def loss(g):
        c = coef._replace(g=[x * g for x in coef.g])
        sums = kernel._scan_statistics(c, f_static, roads, road_of, sizes,
                                       block=kernel.GRAD_BLOCK)[0]
        return sum(jnp.sum(s) for s in sums)

    memory = jax.jit(jax.grad(loss)).lower(1.0).compile().memory_analysis()
    assert memory is not None  # XLA:CPU reports it (the suite runs on the CPU)
    assert memory.temp_size_in_bytes < 256 * 4096 * 4, memory.temp_size_in_bytes


KERNELS = ["scan", pytest.param("native", marks=pytest.mark.skipif(
    not kernel.native.available()[0], reason="no native kernel here"))]


def _packed(tyre_damping: float, n_lanes: int = 16, dtype=np.float64):
    k_s, b_s = stiffness_damping(250.0, np.linspace(1.0, 3.5, n_lanes),
                                 np.linspace(0.1, 0.8, n_lanes))
    pack = kernel.lane_coefficients(Vehicle(tyre_damping=tyre_damping), k_s, b_s, DT,
                                    dtype=dtype)
    roads = jnp.asarray(road_lib.road_samples(road_lib.RoadSpec(length=3.0), [0, 1], 30.0,
                                              DT, dtype=dtype))
    road_of = jnp.asarray(np.arange(n_lanes) % 2, jnp.int32)
    sizes = jnp.array([0, roads.shape[1]], jnp.int32)
    return pack, roads, road_of, sizes


# Row of the pack holding F_dyn's coefficient of u_{k+1} − u_{k−1} (c_p/2dt): after A_d (16),
# A_d B_1 + B_0 (4), B_1 (4), C (12) and C B_1 + D (3).
DV_ROW = 16 + 4 + 4 + 12 + 3


@pytest.mark.parametrize("which", KERNELS)
def test_the_derivative_at_an_undamped_tyre_includes_the_damper_term(which):
    # At c_p = 0 the forward pass runs the undamped recurrence (no damper terms at all); the
    # derivative with respect to the damper coefficient must still be that of the damped one
    # (it was 0 here, and d/dc_p of simulate 0.15 % off), checked against central differences
    # of ordinary calls on either side of 0.
    with enable_x64(True):
        pack, roads, road_of, sizes = _packed(0.0)
        direction = jnp.zeros_like(pack).at[DV_ROW].set(1.0)

        def fdyn(eps):
            m = kernel.lane_statistics(pack + eps * direction, roads, road_of, sizes,
                                       dtype=np.float64, kernel=which)
            return m.fdyn_rms

        _, forward = jax.jit(lambda e: jax.jvp(fdyn, (e,), (1.0,)))(0.0)
        reverse = jax.jit(jax.grad(lambda e: fdyn(e).sum()))(0.0)
        h = 10.0  # c_p = 0.02 N·s/m at dt = 1 ms
        central = (jax.jit(fdyn)(h) - jax.jit(fdyn)(-h)) / (2 * h)
        assert np.all(np.abs(np.asarray(central)) > 0)
        np.testing.assert_allclose(np.asarray(forward), np.asarray(central), rtol=1e-6)
        np.testing.assert_allclose(float(reverse), float(np.sum(central)), rtol=1e-6)


@pytest.mark.parametrize("which", KERNELS[1:])
def test_derivatives_of_a_vmapped_kernel_equal_one_derivative_per_member(which):
    # jax.grad, jax.jacfwd and jax.jit of them around jax.vmap (a shape error, then an
    # untransposable select, in this JAX before the rule put the mapped axis first and ran
    # without a lax.cond), against one jax.grad per member. (The scan kernel is
    # differentiated by the same rule.)
    with enable_x64(True):
        pack, roads, road_of, sizes = _packed(0.0, n_lanes=16)
        scales = jnp.array([0.9, 1.0, 1.15])

        def loss(scale):
            m = kernel.lane_statistics(pack.at[:16].multiply(scale), roads, road_of, sizes,
                                       dtype=np.float64, kernel=which)
            return jnp.sum(m.acc_rms) + 1e-3 * jnp.sum(m.fdyn_rms)

        grad = jax.jit(jax.grad(loss))
        one_by_one = np.array([float(grad(s)) for s in scales])
        assert np.all(np.abs(one_by_one) > 0)
        total = jax.jit(jax.grad(lambda s: jax.vmap(loss)(s).sum()))
        np.testing.assert_allclose(np.asarray(total(scales)), one_by_one, rtol=1e-9)
        jacobian = np.asarray(jax.jit(jax.jacfwd(jax.vmap(loss)))(scales))
        np.testing.assert_allclose(np.diag(jacobian), one_by_one, rtol=1e-9)
        np.testing.assert_array_equal(jacobian - np.diag(np.diag(jacobian)), 0.0)
