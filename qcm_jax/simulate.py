"""The batched time-domain simulator: one pass over time for every simulation at once.

:func:`simulate` is the driver around :mod:`qcm_jax.kernel` (the recurrence and
the loops that run it, pure functions of lanes): a grid of road seeds × designs becomes lanes, road
major, cut into equal chunks; each chunk's roads are synthesized when the chunk runs (memory
O(chunk), never O(seeds × steps)); step counts are rounded up to one of 32 sizes per octave
and the true count is passed as data, so nearby speeds, lengths and time steps share a program.

Under a JAX transformation (``jax.grad``, ``jax.vmap``, ``jax.jvp``, a user's ``jax.jit``) the
driver steps aside: :func:`simulate` becomes one compiled program over the kernel's pure
functions, the vehicle, the designs and any traced road setting being its data.
"""

from __future__ import annotations

import functools
import math
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.sharding import PartitionSpec

from qcm_jax import distributed, limits, native, profiles
from qcm_jax.programs import Program
from qcm_jax import road as road_lib
from qcm_jax.types import (
    COMFORTS,
    HOLDS,
    LANES,
    METHODS,
    STATUS_NONFINITE,
    STATUS_OK,
    TRANSIENTS,
    Metrics,
    Scenario,
    Vehicle,
    is_traced,
)
from qcm_jax.vehicle import (as_numbers, mode_frequencies_hz, validate_design,
                             validate_vehicle)
from qcm_jax.kernel import (
    _advance,
    _coefficients,
    _lane_rows,
    _lanes_vehicle,
    _next_sample,
    _outputs,
    _rows_metrics,
    _sample_after,
    batch_metrics,
    lane_coefficients,
    lane_metrics,
    plant,
)

__all__ = [
    "Scenario",
    "Metrics",
    "STATUS_OK",
    "STATUS_NONFINITE",
    "plant",
    "simulate",
    "trajectories",
    "validate_scenario",
    "n_steps",
    "check_dtype",
    "lane_metrics",
    "batch_metrics",
    "simulate_lanes",
    "drive",
    "lead_in",
    "road_buffer",
    "settle_steps",
    "step_bucket",
    "kernel_name",
]

# Simulations per device in one compiled call. lax.scan: small enough that the carry (≈ 9
# arrays) stays in a core's L2 cache, large enough to hide the per-step overhead (measured:
# ~2k–4k best). Native kernel: its state lives in registers, so only the per-call cost (~1–3 ms:
# dispatch, discretization, threads) limits it; 32k keeps that to a few per cent.
MAX_BATCH_PER_DEVICE = {"scan": 4096, "native": 32768}
# Road samples one chunk may hold (2²⁴ float32 = 64 MiB): caps the chunk of a Monte Carlo run,
# where every lane has a road of its own.
MAX_ROAD_SAMPLES = 1 << 24
# Fewest lanes a chunk holds (256 simulations are ~0.6 ms of the native kernel): small batches
# share one compiled shape instead of compiling their own.
MIN_LANES = 256
# Fewest road rows a chunk holds: one-road and eight-road evaluations share a shape.
MIN_ROWS = 8
# Designs whose coefficients (K ≈ 40 numbers each) are computed once for all chunks of a run.
MAX_SHARED_DESIGNS = 1 << 18
# Per-executable XLA options of the driver's programs: none. The 512-bit-vector option of the
# 12-12 code (+15-18 % for the lax.scan kernel on AVX-512) is gone: a user's jit of
# lane_metrics cannot carry it, and simulate must compute what that jit computes, bit for bit
# (tests/test_transformations.py); on CPU the time loop is the native kernel anyway.
KERNEL_COMPILER_OPTIONS = {}


def n_steps(scenario: Scenario) -> int:
    """Number of time samples T = M + 1 of one simulation (8,334 for the paper's case)."""
    return road_lib.road_grid(scenario.road, scenario.speed, scenario.dt)[0] + 1


def check_dtype(dtype) -> np.dtype:
    """float32 or float64 (which needs ``jax_enable_x64``); anything else is an error."""
    dt = np.dtype(dtype)
    if dt not in (np.float32, np.float64):
        raise ValueError(f"dtype = {dt}: expected float32 or float64")
    if dt == np.float64 and not jax.config.jax_enable_x64:
        raise ValueError(
            "dtype = float64: needs 64-bit JAX; call jax.config.update('jax_enable_x64', True) "
            "first (the CLI's --x64 does this)"
        )
    return dt


def check_numbers(scenario: Scenario) -> None:
    """Raise ``ValueError`` naming the field where a number of ``scenario`` is not a real
    number (a string, None where a number belongs, a complex): before any arithmetic, so
    that the message is ours and not that of whichever operation met it first."""
    for name in Vehicle._fields:
        value = getattr(scenario.vehicle, name)
        if value is not None or name != "static_force":
            as_numbers(name, value)
    road = scenario.road
    for name in ("k", "length", "n_max", "n0", "waviness"):
        as_numbers("road_k" if name == "k" else name, getattr(road, name))
    for name in ("speed", "dt", "settle_time"):
        as_numbers(name, getattr(scenario, name))


def validate_scenario(scenario: Scenario, k_s=None) -> None:
    """Raise ``ValueError`` naming the parameter for anything that cannot be simulated."""
    check_numbers(scenario)
    validate_vehicle(scenario.vehicle)
    road_lib.validate_road(scenario.road, scenario.speed, scenario.dt)
    if scenario.road.profile is not None:  # a measured road: one wheel hop at least
        profiles.check_profile(scenario.road.profile, scenario.speed, scenario.dt,
                               scenario.vehicle, settle_time=scenario.settle_time
                               if scenario.transient == "discard" else 0.0)
    if scenario.hold not in HOLDS:
        raise ValueError(f"hold = {scenario.hold!r}: expected one of {', '.join(HOLDS)}")
    if scenario.hold == "zoh" and np.any(np.asarray(scenario.vehicle.tyre_damping) != 0):
        raise ValueError(
            f"tyre_damping = {float(np.max(scenario.vehicle.tyre_damping)):g} N·s/m with "
            "hold = 'zoh': a road held constant between samples has no velocity for the tyre "
            "damper; use hold = 'foh' or tyre_damping = 0")
    if scenario.transient not in TRANSIENTS:
        raise ValueError(f"transient = {scenario.transient!r}: expected "
                         f"{' or '.join(TRANSIENTS)}")
    if scenario.comfort not in COMFORTS:
        raise ValueError(f"comfort = {scenario.comfort!r}: expected {' or '.join(COMFORTS)}")
    if scenario.transient == "discard":
        settle = float(scenario.settle_time)
        if not math.isfinite(settle) or settle < 0 or settle > 3600:
            raise ValueError(
                f"settle_time = {scenario.settle_time:g} s: must be a number in [0, 3600]"
            )
    if k_s is not None:
        # The sampled outputs must resolve the fastest mode (wheel hop) below Nyquist.
        f_max = float(np.max(mode_frequencies_hz(scenario.vehicle, np.asarray(k_s, float))))
        if scenario.dt >= 1.0 / (2.0 * f_max):
            raise ValueError(
                f"dt = {scenario.dt:g} s: too coarse for the vehicle's fastest mode "
                f"({f_max:.3g} Hz, wheel hop); use dt < {1 / (2 * f_max):.4g} s"
            )


# The driver's two compiled programs. The coefficients (matrix exponentials: the expensive
# compilation, ~1–3 s, ~4× that with W_k) run in blocks of COEF_BLOCK lanes, so one program
# per (hold, comfort, dtype) serves every batch size; the statistics program, compiled per
# chunk shape, holds little but the kernel.
COEF_BLOCK = 1024
_coef_program = Program(lane_coefficients, static_argnames=("hold", "comfort", "dtype"),
                        compiler_options=KERNEL_COMPILER_OPTIONS)
_stats_program = Program(_lane_rows, static_argnames=("comfort", "dtype", "kernel", "unroll"),
                         compiler_options=KERNEL_COMPILER_OPTIONS)


def _blocked_pack(vehicle, k_s, b_s, dt, *, hold, comfort, dtype) -> np.ndarray:
    """:func:`lane_coefficients` of ``n`` lanes (whole vectors) as blocks of
    :data:`COEF_BLOCK` through one compiled program; ``(K, n)`` on the host."""
    return _start_pack(vehicle, k_s, b_s, dt, hold=hold, comfort=comfort, dtype=dtype)()


def _start_pack(vehicle, k_s, b_s, dt, *, hold, comfort, dtype):
    """:func:`_blocked_pack` dispatched: every block is started (JAX runs them
    asynchronously) before any is read, so the host can go on (synthesize roads, trace the
    kernel) while the exponentials run. Returns ``wait(width=n)``, which gives
    ``(K, max(n, width))``.

    The lanes are padded once to whole blocks with copies of the last (every block a view of
    the same host arrays); the last block's padding is computed and dropped.
    """
    n = k_s.shape[0]
    padded = _round_up(n, COEF_BLOCK)

    def lanes(x):
        x = np.asarray(x)
        if padded > n:
            x = np.concatenate([x, np.broadcast_to(x[-1:], (padded - n,))])
        return np.ascontiguousarray(x)

    veh, k_s, b_s = Vehicle(*(lanes(f) for f in vehicle)), lanes(k_s), lanes(b_s)
    parts = [_coef_program(Vehicle(*(f[b0 : b0 + COEF_BLOCK] for f in veh)),
                           k_s[b0 : b0 + COEF_BLOCK], b_s[b0 : b0 + COEF_BLOCK], dt, hold=hold,
                           comfort=comfort, dtype=dtype)
             for b0 in range(0, padded, COEF_BLOCK)]

    def wait(width: int = n) -> np.ndarray:
        """``(K, max(n, width))``: columns past n are copies of the last (never read)."""
        out = np.empty((parts[0].shape[0], max(padded, width)), parts[0].dtype)
        for b, part in enumerate(parts):
            out[:, b * COEF_BLOCK : (b + 1) * COEF_BLOCK] = np.asarray(part)
        out[:, n:] = out[:, n - 1 : n]
        return out[:, : max(n, width)]

    return wait


def _blocked_run(vehicle, k_s, b_s, road_of, roads, sizes, dt, *, hold, comfort, dtype,
                 kernel, unroll, index, stats=None, pack=None) -> jax.Array:
    """:func:`lane_metrics` as the two programs above (lanes already whole vectors), as
    :func:`_lane_rows`' ``(7, n_lanes)`` table.

    ``vehicle``, ``k_s`` and ``b_s`` describe distinct systems and lane l runs system
    ``index[l]`` (``(n_lanes,)`` ints): each system's coefficients are computed once however
    many roads it drives (a design grid over 10 roads: 10× fewer exponentials), and the kernel
    reads each lane's column of them where it is (no per-lane copy to make and transfer). The
    same numbers as if computed per lane (a system's coefficients are its own). ``pack``:
    the systems' coefficients computed already (``(K, n_systems)``, a device array or numpy).
    The columns are padded to the lanes (copies of the last, never read), so a chunk shape
    is one compiled program whatever its number of distinct systems.
    """
    if pack is None:
        pack = _start_pack(vehicle, k_s, b_s, dt, hold=hold, comfort=comfort,
                           dtype=dtype)(len(index))
    index = np.asarray(index, np.int32)
    if stats is not None:
        return stats(pack, road_of, index, roads, sizes)
    return _stats_program(pack, roads, road_of, sizes, index, comfort=comfort, dtype=dtype,
                          kernel=kernel, unroll=unroll)


def _systems_width(n: int, lanes: int) -> int:
    """Columns a run's shared table of ``n`` designs is padded to, in chunks of ``lanes``:
    the lanes where they hold every design (a chunk's shape, as when each chunk had its own
    table), else a power of two (one compiled chunk program per power, not per number of
    designs)."""
    return lanes if n <= lanes else _next_pow2(n)


def simulate_lanes(scenario: Scenario, k_s, b_s, roads, *, n_settle: int = 0,
                   dtype=np.float32, kernel: str | None = None) -> Metrics:
    """:func:`batch_metrics` on the host, through the driver's compiled programs (those
    :func:`simulate` runs): every design over every row of ``roads`` (numpy ``(R, T)``).

    For callers that hold road sequences already (NSGA-II's objective, as a host callback);
    fields ``(R, n_designs)``, bit-identical to :func:`batch_metrics` and :func:`simulate`.
    """
    dtype = np.dtype(dtype)
    roads = np.asarray(roads, dtype)
    n_roads, n_designs = roads.shape[0], len(k_s)
    kernel = native.resolve(kernel)
    lanes = _round_up(n_roads * n_designs, LANES)
    flat = np.minimum(np.arange(lanes), n_roads * n_designs - 1)
    design = flat % n_designs
    t_buf = step_bucket(roads.shape[1], kernel)
    table = np.pad(roads, ((0, 0), (0, t_buf - roads.shape[1])))
    run = _runner(scenario.hold, scenario.comfort, dtype, kernel, 1, None)
    got = run(_lanes_vehicle(scenario.vehicle, (n_designs,), dtype, xp=np),
              np.asarray(k_s, dtype),
              np.asarray(b_s, dtype), (flat // n_designs).astype(np.int32), table,
              np.array([n_settle, roads.shape[1]], np.int32), np.asarray(scenario.dt, dtype),
              index=design)
    rows = np.asarray(got)[:, : n_roads * n_designs]
    return _rows_metrics(rows.reshape(-1, n_roads, n_designs))


def settle_steps(scenario: Scenario) -> int:
    """Samples of lead-in that are simulated but not measured (0 for ``include``)."""
    if scenario.transient == "include":
        return 0
    return int(round(scenario.settle_time / scenario.dt))


def drive(scenario: Scenario, roads):
    """The input sequence each simulation sees, ``(n_roads, T_in)``, of road rows
    ``(n_roads, M + 1)`` (numpy or JAX: the rows keep their array type).

    ``include``: the road from x = 0 to x = L' (M + 1 samples, the paper's ``t = 0:dt:L/v``),
    starting from rest. ``discard``: the road is periodic, so the car first drives the last
    ``settle_time`` seconds of it as a lead-in (wrapping round as often as needed) and the
    statistics cover exactly one period, samples 0 … M−1. Over a whole period the cross terms of
    the harmonics cancel, which is why this steady state matches the spectral method.
    A measured road (``scenario.road.profile``) is not periodic: it is driven as it is, and
    ``discard`` leaves its first ``settle_time`` seconds unmeasured.
    """
    return road_lib.drive_rows(roads, lead_in(scenario))


def lead_in(scenario: Scenario) -> int | None:
    """:func:`qcm_jax.road.drive_rows`' ``n_settle``: None where the road is driven as it is."""
    if scenario.transient == "include" or scenario.road.profile is not None:
        return None
    return settle_steps(scenario)


def n_inputs(scenario: Scenario) -> int:
    """Samples each simulation drives, T_in (lead-in included)."""
    if scenario.road.profile is not None:  # the lead-in is the road's own start
        return n_steps(scenario)
    return n_steps(scenario) - (scenario.transient == "discard") + settle_steps(scenario)


# The native kernel never reads a road sample past n_valid (its loops run to the count it is
# given), so the length of its road buffer costs memory, not time: roads of up to 2¹⁴ samples
# share one buffer length (the paper's 30 and 40 m/s, 8,448 and 6,272 samples: one program per
# lane count instead of two). The lax.scan kernel steps through the whole buffer (masked), so it
# keeps the fine buckets.
MIN_NATIVE_STEPS = 1 << 14


def step_bucket(n: int, kernel: str = "scan") -> int:
    """``n`` samples rounded up to one of 32 sizes per octave (≤ 3.2 % more), and for the
    ``"native"`` kernel to at least :data:`MIN_NATIVE_STEPS`: the length of the compiled
    program's road buffer, so nearby step counts share one compilation."""
    step = max(1, _next_pow2(n) // 64)
    bucket = -(-int(n) // step) * step
    return max(bucket, MIN_NATIVE_STEPS) if kernel == "native" else bucket


def _pad(x, size):
    """Pad the leading axis to ``size`` by repeating the last row (valid, finite values)."""
    extra = size - x.shape[0]
    if extra <= 0:
        return x
    return np.concatenate([x, np.repeat(x[-1:], extra, axis=0)], axis=0)


def simulate(
    scenario: Scenario,
    k_s,
    b_s,
    seeds=(0,),
    *,
    method: str = "time",
    dtype=jnp.float32,
    max_batch: int | None = None,
    unroll: int = 1,
    validate: bool = True,
    on_chunk=None,
    devices=None,
    kernel: str | None = None,
) -> Metrics:
    """RMS metrics of every design driven over every road seed.

    Args:
        scenario: the settings shared by all simulations. Its vehicle and road roughness may
            be traced (``jax.grad``, ``jax.vmap``, ``jax.jvp`` through this function work with
            respect to any vehicle field, K, n0, k_s and b_s).
        k_s: ``(n_designs,)`` suspension stiffness, N/m.
        b_s: ``(n_designs,)`` suspension damping, N·s/m.
        seeds: ``(n_seeds,)`` road seeds; seed s always gives the same road.
        method: ``"time"`` (exact discrete-time simulation) or ``"spectral"`` (periodic steady
            state from the transfer functions, :mod:`qcm_jax.spectral`).
        dtype: float32 (default) or float64 (needs ``jax_enable_x64``).
        max_batch: most simulations run in one compiled call (default per device: 32,768
            with the native kernel, 4,096 with lax.scan); larger grids are chunked (a result
            never depends on the chunking).
        unroll: ``lax.scan`` unroll factor. Measured slower than 1 (the default) at 2 and 4 on
            XLA:CPU, and 4 changed float32 results in the last bits (XLA fuses the unrolled
            steps differently): results are reproducible for a given value, not across values.
        validate: check the inputs (``ValueError`` naming the parameter) before tracing.
        on_chunk: optional ``callback(n_simulations_done_in_chunk)`` (progress bars).
        devices: devices to split the lanes over; default every device JAX has (all
            processes'), see :mod:`qcm_jax.distributed`. Results do not depend on it.
        kernel: time-domain kernel, ``"auto"`` (default, from ``$QCM_JAX_KERNEL``): the
            compiled CPU kernel of :mod:`qcm_jax.native` where it builds, else ``"scan"``
            (``lax.scan``, any backend); ``"native"`` insists on the former. Bit-identical.

    Returns:
        :class:`Metrics`, each field ``(n_seeds, n_designs)``: numpy arrays, or JAX arrays when
        called under a JAX transformation.
    """
    dtype = check_dtype(dtype)
    if is_traced(seeds):
        raise ValueError("seeds: the road seeds pick the roads, which are made before the "
                         "simulation runs, so they cannot be traced (pass them as a list or a "
                         "numpy array, e.g. seeds=range(n), also inside jit or vmap; vmap over "
                         "the designs, the vehicle or the road's K instead)")
    if is_traced(scenario, k_s, b_s):
        return _simulate_traced(scenario, k_s, b_s, seeds, method=method, dtype=dtype,
                                kernel=kernel, unroll=unroll)
    if validate:
        check_numbers(scenario)
        k_s, b_s = as_numbers("k_s", k_s), as_numbers("b_s", b_s)
    k_s = np.atleast_1d(np.asarray(k_s, dtype=np.float64))
    b_s = np.atleast_1d(np.asarray(b_s, dtype=np.float64))
    seeds = np.atleast_1d(np.asarray(seeds))
    if validate:
        if k_s.shape != b_s.shape or k_s.ndim != 1:
            raise ValueError(f"k_s, b_s: shapes {k_s.shape} and {b_s.shape} must be equal and 1-D")
        samples = limits.road_sizes(scenario.road, scenario.speed, scenario.dt)[0]
        limits.check_simulation(scenario, seeds.size, k_s.size, method=method, roads_at_once=min(
            seeds.size, max(2, MAX_ROAD_SAMPLES // max(1, int(min(samples, 2**62))))))
        validate_design(k_s, b_s)
        _validate_seeds(seeds)
        validate_scenario(scenario, k_s)
        if method not in METHODS:
            raise ValueError(f"method = {method!r}: expected time or spectral")
        if method == "spectral" and scenario.road.profile is not None:
            raise ValueError("method = spectral: needs the harmonics of a synthetic road; a "
                             "measured road runs with method = time")
        if max_batch is not None and int(max_batch) < 1:
            raise ValueError(f"max_batch = {max_batch}: must be ≥ 1")
        if kernel is not None and kernel not in native.KERNELS:
            raise ValueError(f"kernel = {kernel!r}: expected one of {', '.join(native.KERNELS)}")
    if method == "spectral":
        from qcm_jax.spectral import spectral_metrics

        return spectral_metrics(scenario, k_s, b_s, seeds, dtype=dtype, max_batch=max_batch)
    mesh = distributed.batch_mesh(devices)
    platform = (mesh.devices.flat[0] if mesh is not None else jax.devices()[0]).platform
    kernel = native.resolve(kernel, platform)
    if max_batch is None:
        max_batch = MAX_BATCH_PER_DEVICE[kernel] * (1 if mesh is None else mesh.size)
    run = _runner(scenario.hold, scenario.comfort, dtype, kernel, int(unroll), mesh)
    return _chunked(run, scenario, k_s.astype(dtype), b_s.astype(dtype), seeds, dtype,
                    int(max_batch), on_chunk, mesh, kernel)


def kernel_name(method: str = "time", kernel: str | None = None) -> str:
    """What :func:`simulate` computes with for ``method`` and ``kernel`` on the default
    backend, as meta.json records it: ``"spectral"``, or the time-domain ``"native"`` or
    ``"scan"`` (bit-identical). A time-domain answer may build the native kernel (once per
    machine, as the run itself does); a spectral one touches nothing of it."""
    if method == "spectral":
        return "spectral"
    return native.resolve(kernel)


def _simulate_traced(scenario, k_s, b_s, seeds, *, method, dtype, kernel, unroll) -> Metrics:
    """:func:`simulate` under a JAX transformation: one compiled computation, no host arrays.

    Whatever the transformation (``jax.grad``, ``jax.vmap``, ``jax.jvp``, with or without the
    caller's ``jax.jit``), the simulation is one ``jax.jit`` program whose data are the
    vehicle, the designs and whichever road settings are traced: a transformation outside a
    jit would otherwise run it operation by operation (~350 small compilations, ~18 s, for
    the first ``jax.grad`` of a mass, then ~3 s a call), where the program compiles once
    (~4.7 s) and a new value of any of them costs the simulation alone (~0.1 s for 8 roads of
    250 m; ``benchmarks/bench_fixed_costs.py --only grad``). The rest of the scenario
    (speed, dt, hold, the road's length, the untraced road settings) is static: the same
    arithmetic as an ordinary call, so the same numbers.
    """
    for name in ("speed", "dt", "settle_time"):
        if is_traced(getattr(scenario, name)):
            raise ValueError(f"{name}: fixes the number of samples, so it cannot be traced "
                             "(differentiate or vmap over vehicle, road roughness or design)")
    if is_traced(scenario.road.length, scenario.road.n_max):
        raise ValueError("road length, n_max: fix the number of samples and harmonics, so "
                         "they cannot be traced")
    seeds = tuple(int(s) for s in np.atleast_1d(np.asarray(seeds)).reshape(-1))
    k_s = jnp.atleast_1d(jnp.asarray(k_s, dtype))
    b_s = jnp.atleast_1d(jnp.asarray(b_s, dtype))
    # The traced program holds every seed's road at once (no chunks under a transformation),
    # and a derivative holds values or tangents for every simulation and step; a jax.vmap
    # around the call runs all its members at once (the roads too where the road is mapped).
    members = _vmap_members((scenario, k_s, b_s))
    limits.check_simulation(scenario, len(seeds), members * int(k_s.shape[0]),
                            roads_at_once=len(seeds) * _vmap_members(scenario.road),
                            method=method)
    modes = set().union(*map(_tracer_kinds, jax.tree_util.tree_leaves((scenario, k_s, b_s))))
    if method == "time" and modes & {"LinearizeTracer", "JVPTracer"}:
        limits.check_derivative(members * len(seeds) * int(k_s.shape[0]), n_inputs(scenario),
                                reverse="LinearizeTracer" in modes, itemsize=dtype.itemsize)
    leaves, rest = jax.tree_util.tree_flatten(scenario._replace(vehicle=None))
    traced = tuple(isinstance(x, jax.core.Tracer) for x in leaves)
    static = tuple(None if t else _Static.of(x) for x, t in zip(leaves, traced))
    return _traced_program(scenario.vehicle, [x for x, t in zip(leaves, traced) if t], k_s, b_s,
                           rest=rest, static=static, seeds=seeds, method=method, dtype=dtype,
                           kernel=kernel, unroll=unroll)


def _inner(x):
    """The value a tracer wraps (a vmap's batched value, a derivative's primal), or None."""
    for name in ("val", "primal"):
        if hasattr(x, name):
            return getattr(x, name)
    return None


def _chain(x):
    """The tracers ``x`` is and wraps, outermost first (none for a concrete value)."""
    while isinstance(x, jax.core.Tracer):
        yield x
        x = _inner(x)


def _tracer_kinds(x) -> set:
    """Names of the tracer types ``x`` is and wraps, whatever their nesting (``{"BatchTracer",
    "LinearizeTracer"}`` for ``jax.vmap`` of ``jax.grad`` and for ``jax.grad`` of
    ``jax.vmap``)."""
    return {type(t).__name__ for t in _chain(x)}


def _vmap_members(tree) -> int:
    """How many members the ``jax.vmap`` transformations around this call map over (nested
    ones multiply, and a vmap over a derivative's tangents, as ``jax.jacfwd``'s, multiplies
    too: each direction carries a tangent of every simulation), seen through the leaves of
    ``tree``; 1 outside any vmap. Each member is a simulation of its own held at once.
    (Inside a ``jax.jit`` that a vmap wraps, the members are not visible: 1.)"""
    return max([1] + [_members(leaf) for leaf in jax.tree_util.tree_leaves(tree)])


def _members(x) -> int:
    n = 1
    for t in _chain(x):
        dim, inner = getattr(t, "batch_dim", None), _inner(t)
        if isinstance(dim, int) and inner is not None:
            n *= int(np.shape(inner)[dim])
        n *= _members(getattr(t, "tangent", None))
    return n


class _Static:
    """A concrete array among a traced scenario's static settings, hashed by its numbers."""

    def __init__(self, x):
        self.value = np.asarray(x)
        self._key = (self.value.dtype.str, self.value.shape, self.value.tobytes())

    @classmethod
    def of(cls, x):
        return cls(x) if isinstance(x, (jax.Array, np.ndarray)) else x

    def __hash__(self):
        return hash(self._key)

    def __eq__(self, other):
        return isinstance(other, _Static) and self._key == other._key


@partial(jax.jit, static_argnames=("rest", "static", "seeds", "method", "dtype", "kernel",
                                   "unroll"))
def _traced_program(vehicle, traced, k_s, b_s, *, rest, static, seeds, method, dtype, kernel,
                    unroll) -> Metrics:
    """:func:`_simulate_traced`'s program: the scenario put back together from the vehicle,
    the traced road settings and the static rest, then simulated."""
    values = iter(traced)
    leaves = [next(values) if x is None else x.value if isinstance(x, _Static) else x
              for x in static]
    scenario = jax.tree_util.tree_unflatten(rest, leaves)._replace(vehicle=vehicle)
    seeds = np.asarray(seeds)
    n_designs = k_s.shape[0]
    if method == "spectral":
        from qcm_jax.spectral import harmonic_frequencies_hz, spectral_rms

        freqs, amps = harmonic_frequencies_hz(scenario, xp=jnp)
        acc, fdyn, travel = spectral_rms(k_s, b_s, jnp.asarray(freqs, dtype),
                                         jnp.asarray(amps, dtype),
                                         vehicle=_lanes_vehicle(scenario.vehicle, (), dtype),
                                         weighted=scenario.comfort == "weighted")
        shape = (len(seeds), n_designs)
        finite = jnp.isfinite(acc) & jnp.isfinite(fdyn) & jnp.isfinite(travel)
        status = jnp.where(finite, STATUS_OK, STATUS_NONFINITE).astype(jnp.int32)
        nan = jnp.full(shape, jnp.nan, dtype)
        return Metrics(*(jnp.broadcast_to(x, shape) for x in (acc, fdyn, travel)), nan, nan,
                       nan, jnp.broadcast_to(status, shape))
    roads = drive(scenario, _road_table(scenario, seeds, dtype))
    return batch_metrics(scenario, k_s, b_s, roads, n_settle=settle_steps(scenario),
                         dtype=dtype, unroll=unroll, kernel=kernel)


def _road_table(scenario: Scenario, seeds, dtype):
    """Road samples ``(n_seeds, M + 1)`` of ``seeds``: on the device, through the cached road
    program (its amplitudes are data: a new roughness compiles nothing)."""
    return road_lib.road_samples(scenario.road, seeds, scenario.speed, scenario.dt, dtype=dtype)


def _validate_seeds(seeds: np.ndarray) -> None:
    if seeds.size == 0:
        raise ValueError("seeds: no road seeds given; expected at least one")
    if not np.issubdtype(seeds.dtype, np.integer):
        raise ValueError(f"seeds = {seeds.flat[0]}: road seeds must be integers")
    if (seeds < 0).any() or (seeds >= 2**32).any():
        raise ValueError(f"seed = {seeds[(seeds < 0) | (seeds >= 2**32)][0]}: must be in [0, 2³²)")


@functools.lru_cache(maxsize=64)
def _runner(hold, comfort, dtype, kernel, unroll, mesh):
    """The compiled chunk programs: ``run(vehicle, k_s, b_s, road_of, roads, sizes, dt)`` on
    host arrays of whole SIMD vectors of lanes.

    With a mesh the kernel's lanes are split over its devices (``shard_map``, roads
    replicated): every device runs the kernel on its own lanes, with no collective at all
    (letting the SPMD partitioner split the batched ``expm`` instead inserted cross-device
    reductions that deadlocked XLA:CPU at a few thousand designs).
    """
    static = dict(hold=hold, comfort=comfort, dtype=dtype, kernel=kernel, unroll=unroll)
    if mesh is None:
        return partial(_blocked_run, **static)
    lane, rep = PartitionSpec(distributed.AXIS), PartitionSpec()

    def run(pack, road_of, system, roads, sizes):
        return _lane_rows(pack, roads, road_of, sizes, system, comfort=comfort, dtype=dtype,
                          kernel=kernel, unroll=unroll)

    mapped = jax.jit(jax.shard_map(run, mesh=mesh, in_specs=(rep, lane, lane, rep, rep),
                                   out_specs=PartitionSpec(None, distributed.AXIS),
                                   check_vma=False), compiler_options=KERNEL_COMPILER_OPTIONS)

    def sharded(pack, road_of, system, roads, sizes):
        specs = (rep, lane, lane, rep, rep)
        return mapped(*(distributed.to_global(np.asarray(a), mesh, sp)
                        for a, sp in zip((pack, road_of, system, roads, sizes), specs)))

    # The coefficients as on one device (the same program, so the same bits), replicated; the
    # kernel on every device's share of the lanes.
    return partial(_blocked_run, stats=sharded, **static)


def _next_pow2(n: int) -> int:
    return 1 << max(0, int(n) - 1).bit_length()


def _round_up(n: int, step: int) -> int:
    return -(-int(n) // step) * step


class _Plan(NamedTuple):
    """How a grid of ``n_roads × n_designs`` simulations is cut into equal chunks of lanes."""

    lanes: int  # simulations per chunk (whole SIMD vectors on every device)
    rows: int  # road rows per chunk (the roads that chunk's lanes drive, padded)
    chunks: int


def _plan(n_roads: int, n_designs: int, max_batch: int, per_device: int, n_samples: int
          ) -> _Plan:
    """The chunking of a road-major grid: few chunks, few shapes, bounded road memory.

    A chunk of L consecutive lanes drives at most ⌊(L − 1)/n_designs⌋ + 2 roads. Chunks hold
    at most ``max_batch`` lanes and :data:`MAX_ROAD_SAMPLES` road samples. Every chunk shape
    is one compilation, so the shapes come from a short list shared by every call: a grid that
    fits in one chunk takes a power of two from :data:`MIN_LANES` up (≤ 2× padding, a few ms
    of work on a small batch: the studies' many small evaluations share a handful of shapes);
    a bigger one is cut into equal chunks (a vector of padding each, one shape per grid size:
    their work dwarfs a compilation); the road rows are a power of two from
    :data:`MIN_ROWS` up (a padded row is one more road synthesized, ~0.2 ms).
    """
    total = n_roads * n_designs
    cap = max(per_device, max_batch // per_device * per_device)
    row_cap = max(2, MAX_ROAD_SAMPLES // max(1, n_samples))
    if n_designs < cap:  # lanes span several roads: keep the chunk's roads within the cap
        cap = max(per_device, min(cap, (row_cap - 1) * n_designs) // per_device * per_device)
    chunks = -(-total // cap)
    if chunks == 1:
        lanes = max(total, min(MIN_LANES, cap))
        lanes = min(_round_up(_next_pow2(lanes), per_device), cap)
    else:  # equal chunks, whole vectors: at most a vector per chunk of padding
        lanes = _round_up(-(-total // chunks), per_device)
    rows = min(n_roads, (lanes - 1) // n_designs + 2)
    rows = max(rows, min(max(MIN_ROWS, _next_pow2(rows)), row_cap))
    return _Plan(lanes, rows, -(-total // lanes))


def _chunked(run, scenario: Scenario, k_s, b_s, seeds, dtype, max_batch: int, on_chunk=None,
             mesh=None, kernel: str = "scan") -> Metrics:
    """Run the grid ``seeds × designs`` as chunks of lanes (road major); fields ``(R, D)``.

    Every chunk has the same shape (the last is padded with copies of its last lane and
    trimmed), so one compilation serves all of them; each chunk's roads are synthesized just
    before it runs. Determinism: every chunk is whole SIMD vectors per device, so each
    simulation takes the same instructions whatever the batch, chunking, order or device count.
    """
    n_roads, n_designs = len(seeds), len(k_s)
    n_settle, t_in = settle_steps(scenario), n_inputs(scenario)
    t_buf = step_bucket(t_in, kernel)
    per_device = LANES * (1 if mesh is None else mesh.size)
    plan = _plan(n_roads, n_designs, max_batch, per_device, t_buf)
    if plan.rows > MIN_ROWS and t_buf > step_bucket(t_in):
        # Many roads a chunk (Monte Carlo): the native kernel's one long buffer would be
        # mostly padding to copy, and it would halve the roads a chunk may hold; such chunks
        # have shapes of their own anyway. (The kernel never reads past t_in: same numbers.)
        t_buf = step_bucket(t_in)
        plan = _plan(n_roads, n_designs, max_batch, per_device, t_buf)
    sizes = np.array([n_settle, t_in], np.int32)
    dt = np.asarray(scenario.dt, dtype)
    total = n_roads * n_designs
    out = [np.empty(total, dtype) for _ in Metrics._fields[:-1]] + [np.empty(total, np.int32)]
    table_key, table = None, None
    pack_all = pending = None
    if n_designs <= MAX_SHARED_DESIGNS:  # every chunk's designs, once
        # started now, read once the first chunk's roads are made (they overlap); on the
        # device once, and every chunk's lanes read their design's column there
        pending = _start_pack(_lanes_vehicle(scenario.vehicle, (n_designs,), dtype, xp=np),
                              k_s, b_s, dt, hold=scenario.hold, comfort=scenario.comfort,
                              dtype=dtype)
    for c in range(plan.chunks):
        i0 = c * plan.lanes
        n_real = min(plan.lanes, total - i0)
        flat = np.minimum(np.arange(i0, i0 + plan.lanes), i0 + n_real - 1)
        road, design = flat // n_designs, flat % n_designs
        r0 = int(road[0])
        if table_key != r0:  # consecutive chunks of a wide grid drive the same roads
            rows = _pad(seeds[r0 : r0 + plan.rows], plan.rows)
            table_key, table = r0, road_buffer(scenario, rows, dtype, t_buf)
        road_of = (road - r0).astype(np.int32)
        if pending is None:  # each design's exponential once, however many roads
            uniq, index = np.unique(design, return_inverse=True)
            vehicle = _lanes_vehicle(scenario.vehicle, (len(uniq),), dtype, xp=np)
            got = run(vehicle, k_s[uniq], b_s[uniq], road_of, table, sizes, dt, index=index)
        else:
            if pack_all is None:
                pack_all = pending(_systems_width(n_designs, plan.lanes))
                pack_all = pack_all if mesh is not None else jax.device_put(pack_all)
            got = run(None, None, None, road_of, table, sizes, dt, pack=pack_all, index=design)
        for o, f in zip(out, distributed.to_host(got)):
            o[i0 : i0 + n_real] = f[:n_real]
        if on_chunk is not None:
            on_chunk(n_real)
    return Metrics(*(o.reshape(n_roads, n_designs) for o in out))


def road_buffer(scenario: Scenario, seeds, dtype, length: int):
    """:func:`drive`'s input sequences of ``seeds``, zero-padded to ``length`` samples,
    ``(len(seeds), length)``: what the kernel reads (simulate's chunks, NSGA-II's objective).
    Synthetic roads are made on the device and left there (a Monte Carlo chunk's table no
    longer goes to the host and back, ~65 MB each way), a measured road on the host."""
    if scenario.road.profile is None:
        return road_lib.road_inputs(scenario.road, seeds, scenario.speed, scenario.dt,
                                    n_settle=lead_in(scenario), length=length, dtype=dtype)
    roads = drive(scenario, np.asarray(_road_table(scenario, seeds, dtype)))
    return np.pad(roads, ((0, 0), (0, length - roads.shape[1])))


@partial(jax.jit, static_argnames=("hold", "comfort", "dtype"))
def _trajectory_batch(vehicle, k_s, b_s, roads, dt, *, hold, comfort, dtype):
    coef = _coefficients(_lanes_vehicle(vehicle, k_s.shape, dtype), k_s, b_s, dt, hold=hold,
                         comfort=comfort, dtype=dtype)
    roads = roads.astype(dtype)
    u_t = roads.T[:, :, None]  # (T, R, 1): one sample per road, shared by all designs
    shape = (roads.shape[0], k_s.shape[0])
    coef = jax.tree.map(lambda x: jnp.broadcast_to(x, shape), coef)
    xi0 = [-b * u_t[0] for b in coef.b1]

    def step(carry, inp):
        xi, u_prev = carry
        u, t = inp
        u_next = _sample_after(_next_sample(u_t, t), t, u_prev, u, u_t.shape[0])
        return (_advance(coef, xi, u), u), jnp.stack(_outputs(coef, xi, u, u_prev, u_next), -1)

    steps = jnp.arange(u_t.shape[0], dtype=jnp.int32)
    _, ys = lax.scan(step, (xi0, u_t[0]), (u_t, steps))
    return ys  # (T, R, D, n_outputs)


def trajectories(scenario: Scenario, k_s, b_s, seeds=(0,), *, dtype=jnp.float32):
    """Full output histories for a handful of simulations (for plots).

    Returns:
        ``(t, h, y)``: t ``(T,)`` s, h ``(n_seeds, T)`` road heights in m, and
        y ``(n_seeds, n_designs, T, 3)`` outputs [z̈_s (m/s², weighted if so set), F_dyn (N),
        travel (m)]. The transient setting is ignored: the whole run is returned.
    """
    dtype = check_dtype(dtype)
    k_s = np.atleast_1d(np.asarray(k_s, np.float64))
    b_s = np.atleast_1d(np.asarray(b_s, np.float64))
    seeds = np.atleast_1d(np.asarray(seeds))
    limits.check_trajectory(scenario, k_s.size, seeds.size)
    validate_design(k_s, b_s)
    _validate_seeds(seeds)
    validate_scenario(scenario, k_s)
    roads = _road_table(scenario, seeds, dtype)
    ys = _trajectory_batch(scenario.vehicle, jnp.asarray(k_s, dtype), jnp.asarray(b_s, dtype),
                           roads, jnp.asarray(scenario.dt, dtype), hold=scenario.hold,
                           comfort=scenario.comfort, dtype=dtype)
    t = np.arange(roads.shape[1]) * scenario.dt
    return t, np.asarray(roads), np.asarray(jnp.moveaxis(ys, 0, 2))
