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
