"""The batched time-domain simulator: one pass over time for every simulation at once.

A batch is a grid of road seeds × designs at one speed. Every design driven over a road shares
that road's samples; the state of each simulation is its own. The scan carries the state and
running sums (Σy², max|F_dyn|, lift-off count), so RMS values need no stored trajectory and the
memory is O(batch), independent of the number of steps.

Layout (the performance-critical choice): the state is a Python list of n arrays, one per state
component, each shaped ``(n_roads, n_designs)``; the recurrence is written out component by
component at trace time, so XLA sees plain fused elementwise arithmetic rather than a batched
4×4 matrix product. Structurally zero output coefficients are skipped.

The FOH recurrence x_{k+1} = A_d x_k + B_0 u_k + B_1 u_{k+1} (see :mod:`qcm_jax.discretize`)
is run in the shifted state ξ_k = x_k − B_1 u_k, for which ξ_{k+1} = A_d ξ_k + (A_d B_1 + B_0) u_k
and y_k = C ξ_k + (C B_1 + D) u_k: one input sample per step, the same arithmetic.

On a CPU the same recurrence normally runs as the compiled custom call of :mod:`qcm_jax.native`
(``_native_statistics``: state in registers, a thread per core, ~6× faster), which performs
these operations in this order and so gives bit-identical results; the scan below
(``_scan_statistics``) runs on other backends, without a C++ compiler, and for derivatives.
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

from qcm_jax import distributed, native, weighting
from qcm_jax import road as road_lib
from qcm_jax.discretize import HOLDS, discretize
from qcm_jax.vehicle import (
    Vehicle,
    mode_frequencies_hz,
    state_space,
    validate_design,
    validate_vehicle,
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
    "batch_metrics",
    "drive",
    "settle_steps",
]

STATUS_OK = 0
STATUS_NONFINITE = 1
TRANSIENTS = ("include", "discard")
COMFORTS = ("unweighted", "weighted")
METHODS = ("time", "spectral")
# Simulations per device in one compiled call. lax.scan: small enough that the carry (≈ 9
# arrays) stays in a core's L2 cache, large enough to hide the per-step overhead (measured:
# ~2k–4k best). Native kernel: its state lives in registers, so only the per-call cost (~1–3 ms:
# dispatch, discretization, threads) limits it; 32k keeps that to a few per cent.
MAX_BATCH_PER_DEVICE = {"scan": 4096, "native": 32768}
LANES = 16  # AVX-512 holds 16 float32: chunks keep whole vectors of designs
# Per-executable XLA options of the kernel (not global flags: nothing else in the process
# changes). 512-bit vectors on AVX-512 CPUs: +15-18 % simulations/s on the paper's workload and
# bit-identical results (measured, benchmarks/README.md); ignored on other backends.
KERNEL_COMPILER_OPTIONS = {"xla_cpu_prefer_vector_width": 512}


class Scenario(NamedTuple):
    """Everything but the design and the road seed that fixes a simulation's result.

    Attributes:
        vehicle: fixed quarter-car parameters (Table 4).
        road: road roughness and harmonics (eq. 15).
        speed: v in m/s.
        dt: time step in s.
        hold: ``"foh"`` (road linear between samples, as ``lsim``) or ``"zoh"``.
        transient: ``"include"`` (statistics from t = 0, the car starting at rest as in the
            paper) or ``"discard"`` (statistics only after ``settle_time``).
        settle_time: s, discarded when ``transient == "discard"``.
        comfort: ``"unweighted"`` RMS z̈_s (the paper) or ``"weighted"`` by ISO 2631-1 W_k.
    """

    vehicle: Vehicle = Vehicle()
    road: road_lib.RoadSpec = road_lib.RoadSpec()
    speed: float = 30.0
    dt: float = 1e-3
    hold: str = "foh"
    transient: str = "include"
    settle_time: float = 2.0
    comfort: str = "unweighted"


class Metrics(NamedTuple):
    """Per-simulation results; every field has shape ``(n_seeds, n_designs)``.

    Attributes:
        acc_rms: RMS sprung-mass acceleration z̈_s, m/s² (W_k-weighted when comfort = weighted).
        fdyn_rms: RMS dynamic tyre force F_dyn, N.
        travel_rms: RMS suspension travel z_s − z_p, m.
        fdyn_max: max |F_dyn| over the window, N (NaN from the spectral method).
        liftoff_fraction: fraction of samples with F_stat + F_dyn < 0 (NaN from spectral).
        status: ``STATUS_OK`` or ``STATUS_NONFINITE`` (a NaN/inf appeared in the simulation).
    """

    acc_rms: jax.Array
    fdyn_rms: jax.Array
    travel_rms: jax.Array
    fdyn_max: jax.Array
    liftoff_fraction: jax.Array
    status: jax.Array


def plant(vehicle: Vehicle, k_s, b_s, comfort: str = "unweighted", *, xp=jnp):
    """Continuous (A, B, C, D) of the simulated system, outputs [z̈_s, F_dyn, travel].

    With ``comfort="weighted"`` the ISO 2631-1 W_k filter (8 states, :mod:`qcm_jax.weighting`)
    is appended in series with the acceleration output, and the acceleration output is
    replaced by the weighted one: the combined 12-state system is still discretized exactly,
    so the weighting suffers no frequency warping.
    """
    A, B, C, D = state_space(vehicle, k_s, b_s, xp=xp)
    if comfort == "unweighted":
        return A, B, C, D
    wk = weighting.wk_state_space()
    aw, bw, cw = (xp.asarray(m, dtype=A.dtype) for m in (wk.A, wk.B, wk.C))
    batch = A.shape[:-2]
    n, nw = A.shape[-1], aw.shape[0]
    c_acc = C[..., 0:1, :]  # z̈_s = c_acc x (no feedthrough from h)
    top = xp.concatenate([A, xp.zeros(batch + (n, nw), A.dtype)], -1)
    bottom = xp.concatenate([bw @ c_acc, xp.broadcast_to(aw, batch + (nw, nw))], -1)
    A2 = xp.concatenate([top, bottom], -2)
    B2 = xp.concatenate([B, xp.zeros(batch + (nw, 1), A.dtype)], -2)
    acc_w = xp.concatenate(
        [xp.zeros(batch + (1, n), A.dtype), xp.broadcast_to(cw, batch + (1, nw))], -1
    )
    C2 = xp.concatenate([acc_w, xp.concatenate([C[..., 1:, :], xp.zeros(batch + (2, nw), A.dtype)], -1)], -2)
    return A2, B2, C2, D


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


def validate_scenario(scenario: Scenario, k_s=None) -> None:
    """Raise ``ValueError`` naming the parameter for anything that cannot be simulated."""
    validate_vehicle(scenario.vehicle)
    road_lib.validate_road(scenario.road, scenario.speed, scenario.dt)
    if scenario.hold not in HOLDS:
        raise ValueError(f"hold = {scenario.hold!r}: expected one of {', '.join(HOLDS)}")
    if scenario.transient not in TRANSIENTS:
        raise ValueError(f"transient = {scenario.transient!r}: expected include or discard")
    if scenario.comfort not in COMFORTS:
        raise ValueError(f"comfort = {scenario.comfort!r}: expected unweighted or weighted")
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


class _Coefficients(NamedTuple):
    """Per-design recurrence coefficients, each ``(n_designs,)``, nested lists by index."""

    a: list  # a[i][j]: A_d
    g: list  # g[i]: A_d B_1 + B_0
    b1: list  # b1[i]: B_1 (to start from x_0 = 0: ξ_0 = −B_1 u_0)
    c: list  # c[m][j]: C, None where structurally zero
    du: list  # du[m]: C B_1 + D


def _coefficients(scenario: Scenario, k_s, b_s, dtype) -> _Coefficients:
    A, B, C, D = plant(scenario.vehicle, k_s, b_s, scenario.comfort)
    A = A.astype(dtype)
    disc = discretize(A, B.astype(dtype), scenario.dt, scenario.hold)
    g = (disc.a @ disc.b1 + disc.b0)[..., 0]
    b1 = disc.b1[..., 0]
    C = C.astype(dtype)
    du = (C @ disc.b1)[..., 0] + D[..., 0].astype(dtype)
    # The structure of C does not depend on the design: read it from a probe design.
    _, _, c_probe, _ = plant(scenario.vehicle, np.ones(1), np.ones(1), scenario.comfort, xp=np)
    nonzero = c_probe[0] != 0
    n = A.shape[-1]
    return _Coefficients(
        a=[[disc.a[:, i, j] for j in range(n)] for i in range(n)],
        g=[g[:, i] for i in range(n)],
        b1=[b1[:, i] for i in range(n)],
        c=[[C[:, m, j] if nonzero[m, j] else None for j in range(n)] for m in range(C.shape[1])],
        du=[du[:, m] for m in range(C.shape[1])],
    )


def _outputs(coef: _Coefficients, xi, u):
    ys = []
    for c_row, du in zip(coef.c, coef.du):
        y = du * u
        for c, x in zip(c_row, xi):
            if c is not None:
                y = y + c * x
        ys.append(y)
    return ys


def _advance(coef: _Coefficients, xi, u):
    new = []
    for a_row, g in zip(coef.a, coef.g):
        x = g * u
        for a, xj in zip(a_row, xi):
            x = x + a * xj
        new.append(x)
    return new


@partial(jax.jit, static_argnames=("scenario", "n_settle", "dtype", "unroll", "kernel"),
         compiler_options=KERNEL_COMPILER_OPTIONS)
def _run_batch(k_s, b_s, roads, *, scenario, n_settle, dtype, unroll, kernel="scan"):
    """Metrics for ``roads (n_roads, T)`` × designs ``(n_designs,)``; fields ``(R, D)``."""
    return batch_metrics(scenario, k_s, b_s, roads, n_settle=n_settle, dtype=dtype,
                         unroll=unroll, kernel=kernel)


def batch_metrics(scenario: Scenario, k_s, b_s, roads, *, n_settle: int = 0,
                  dtype=np.float32, unroll: int = 1, kernel: str | None = None) -> Metrics:
    """The kernel as a pure, traceable function (the optimizer calls it inside its own jit).

    Args:
        scenario: static settings.
        k_s, b_s: ``(n_designs,)`` traced arrays, N/m and N·s/m (differentiable with either
            kernel: the native one takes its derivatives from the ``lax.scan`` one).
        roads: ``(n_roads, T_in)`` input sequences from :func:`drive`.
        n_settle: leading samples that advance the state but are not measured.
        unroll: ``lax.scan`` unroll factor (scan kernel only).
        kernel: ``"native"``, ``"scan"``, ``"auto"`` or None (``$QCM_JAX_KERNEL``, default auto);
            see :mod:`qcm_jax.native`. Both give bit-identical results on CPU.

    Returns:
        :class:`Metrics` with fields ``(n_roads, n_designs)``.
    """
    dtype = np.dtype(dtype)
    coef = _coefficients(scenario, k_s, b_s, dtype)
    roads = roads.astype(dtype)
    f_static = scenario.vehicle.static_load
    if native.resolve(kernel) == "native":
        sums, fmax, lift = _native_statistics(coef, roads, n_settle, f_static)
    else:
        sums, fmax, lift = _scan_statistics(coef, roads, n_settle, f_static, unroll)
    count = roads.shape[1] - n_settle
    acc, fdyn, travel = (jnp.sqrt(s / count) for s in sums)
    finite = jnp.isfinite(acc) & jnp.isfinite(fdyn) & jnp.isfinite(travel) & jnp.isfinite(fmax)
    status = jnp.where(finite, STATUS_OK, STATUS_NONFINITE).astype(jnp.int32)
    return Metrics(acc, fdyn, travel, fmax, lift / count, status)


def _scan_statistics(coef: _Coefficients, roads, n_settle: int, f_static: float, unroll: int = 1):
    """(Σy² per output, max|F_dyn|, lift-off count), each ``(n_roads, n_designs)``, by lax.scan."""
    dtype = roads.dtype
    shape = (roads.shape[0], coef.g[0].shape[0])
    u_t = roads.T[:, :, None]  # (T, R, 1): one sample per road, shared by all designs
    xi0 = [-b * u_t[0] + jnp.zeros(shape, dtype) for b in coef.b1]
    f_static = jnp.asarray(f_static, dtype)

    def settle(xi, u):
        return _advance(coef, xi, u), None

    def measure(carry, u):
        xi, sums, fmax, lift = carry
        acc, fdyn, travel = _outputs(coef, xi, u)
        sums = (sums[0] + acc * acc, sums[1] + fdyn * fdyn, sums[2] + travel * travel)
        fmax = jnp.maximum(fmax, jnp.abs(fdyn))
        lift = lift + (fdyn < -f_static).astype(dtype)
        return (_advance(coef, xi, u), sums, fmax, lift), None

    xi = xi0
    if n_settle:
        xi, _ = lax.scan(settle, xi, u_t[:n_settle], unroll=unroll)
    zeros = jnp.zeros(shape, dtype)
    init = (xi, (zeros, zeros, zeros), zeros, zeros)
    (_, sums, fmax, lift), _ = lax.scan(measure, init, u_t[n_settle:], unroll=unroll)
    return sums, fmax, lift


def _pack(coef: _Coefficients):
    """``(K, n_designs)`` rows in the native kernel's order, and the nonzero mask of C."""
    zero = jnp.zeros_like(coef.g[0])
    c_rows = [c if c is not None else zero for row in coef.c for c in row]
    mask = sum(1 << i for i, c in enumerate(c for row in coef.c for c in row) if c is not None)
    rows = [a for row in coef.a for a in row] + list(coef.g) + list(coef.b1) + c_rows
    return jnp.stack(rows + list(coef.du)), mask


def _unpack(pack, n: int, m: int, mask: int) -> _Coefficients:
    rows = list(pack)
    a, rows = rows[: n * n], rows[n * n :]
    g, b1, rows = rows[:n], rows[n : 2 * n], rows[2 * n :]
    c, du = rows[: m * n], rows[m * n :]
    c = [ci if mask >> i & 1 else None for i, ci in enumerate(c)]
    return _Coefficients(a=[a[i * n : (i + 1) * n] for i in range(n)], g=g, b1=b1,
                         c=[c[j * n : (j + 1) * n] for j in range(m)], du=du)


def _native_statistics(coef: _Coefficients, roads, n_settle: int, f_static: float):
    """What :func:`_scan_statistics` returns, from the compiled kernel of :mod:`qcm_jax.native`."""
    pack, mask = _pack(coef)
    static = (len(coef.g), len(coef.du), mask, int(n_settle), float(f_static))
    stats = _native_packed(pack, roads, static)
    m = len(coef.du)
    return tuple(stats[:m]), stats[m], stats[m + 1]


@partial(jax.custom_jvp, nondiff_argnums=(2,))
def _native_packed(pack, roads, static):
    n, m, mask, n_settle, f_static = static
    return native.recurrence(pack, roads, n_states=n, n_outputs=m, c_mask=mask,
                             n_settle=n_settle, f_static=f_static)


@_native_packed.defjvp
def _native_packed_jvp(static, primals, tangents):
    """Values and derivatives of the same arithmetic, through the ``lax.scan`` kernel (its
    values equal the native kernel's bit for bit, so they are not computed a second time)."""
    n, m, mask, n_settle, f_static = static

    def scan(pack, roads):
        sums, fmax, lift = _scan_statistics(_unpack(pack, n, m, mask), roads, n_settle, f_static)
        return jnp.stack([*sums, fmax, lift])

    return jax.jvp(scan, primals, tangents)


def settle_steps(scenario: Scenario) -> int:
    """Samples of lead-in that are simulated but not measured (0 for ``include``)."""
    if scenario.transient == "include":
        return 0
    return int(round(scenario.settle_time / scenario.dt))


def drive(scenario: Scenario, roads):
    """The input sequence each simulation sees, ``(n_roads, T_in)``.

    ``include``: the road from x = 0 to x = L' (M + 1 samples, the paper's ``t = 0:dt:L/v``),
    starting from rest. ``discard``: the road is periodic, so the car first drives the last
    ``settle_time`` seconds of it as a lead-in (wrapping round as often as needed) and the
    statistics cover exactly one period, samples 0 … M−1. Over a whole period the cross terms of
    the harmonics cancel, which is why this steady state matches the spectral method.
    """
    n_settle = settle_steps(scenario)
    if scenario.transient == "include":
        return roads
    period = roads.shape[-1] - 1
    lead = np.arange(-n_settle, 0) % period
    return jnp.concatenate([roads[:, lead], roads[:, :period]], axis=-1)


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
        scenario: the settings shared by all simulations.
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
        devices: devices to split the design axis over; default every device JAX has (all
            processes'), see :mod:`qcm_jax.distributed`. Results do not depend on it.
        kernel: time-domain kernel, ``"auto"`` (default, from ``$QCM_JAX_KERNEL``): the
            compiled CPU kernel of :mod:`qcm_jax.native` where it builds, else ``"scan"``
            (``lax.scan``, any backend); ``"native"`` insists on the former. Bit-identical.

    Returns:
        :class:`Metrics` of numpy arrays, each field ``(n_seeds, n_designs)``.

    """
    dtype = check_dtype(dtype)
    k_s = np.atleast_1d(np.asarray(k_s, dtype=np.float64))
    b_s = np.atleast_1d(np.asarray(b_s, dtype=np.float64))
    seeds = np.atleast_1d(np.asarray(seeds))
    if validate:
        if k_s.shape != b_s.shape or k_s.ndim != 1:
            raise ValueError(f"k_s, b_s: shapes {k_s.shape} and {b_s.shape} must be equal and 1-D")
        validate_design(k_s, b_s)
        _validate_seeds(seeds)
        validate_scenario(scenario, k_s)
        if method not in METHODS:
            raise ValueError(f"method = {method!r}: expected time or spectral")
        if max_batch is not None and int(max_batch) < 1:
            raise ValueError(f"max_batch = {max_batch}: must be ≥ 1")
        if kernel is not None and kernel not in native.KERNELS:
            raise ValueError(f"kernel = {kernel!r}: expected one of {', '.join(native.KERNELS)}")
    if method == "spectral":
        from qcm_jax.spectral import spectral_metrics

        return spectral_metrics(scenario, k_s, b_s, seeds, dtype=dtype, max_batch=max_batch)
    roads = drive(scenario, road_lib.road_samples(
        scenario.road, seeds, scenario.speed, scenario.dt, dtype=dtype))
    mesh = distributed.batch_mesh(devices)
    platform = (mesh.devices.flat[0] if mesh is not None else jax.devices()[0]).platform
    kernel = native.resolve(kernel, platform)
    if max_batch is None:
        max_batch = MAX_BATCH_PER_DEVICE[kernel] * (1 if mesh is None else mesh.size)
    if mesh is None:
        def run(ks, bs, rd):
            return _run_batch(ks, bs, rd, scenario=scenario, n_settle=settle_steps(scenario),
                              dtype=dtype, unroll=int(unroll), kernel=kernel)
    else:
        run = _sharded_runner(scenario, settle_steps(scenario), dtype, int(unroll), mesh,
                              kernel)
    return _chunked(run, k_s.astype(dtype), b_s.astype(dtype), roads, max_batch, on_chunk, mesh)


def _validate_seeds(seeds: np.ndarray) -> None:
    if seeds.size == 0:
        raise ValueError("seeds: no road seeds given; expected at least one")
    if not np.issubdtype(seeds.dtype, np.integer):
        raise ValueError(f"seeds = {seeds.flat[0]}: road seeds must be integers")
    if (seeds < 0).any() or (seeds >= 2**32).any():
        raise ValueError(f"seed = {seeds[(seeds < 0) | (seeds >= 2**32)][0]}: must be in [0, 2³²)")


@functools.lru_cache(maxsize=64)
def _sharded_runner(scenario, n_settle, dtype, unroll, mesh, kernel="scan"):
    """``_run_batch`` with the design axis split over ``mesh`` (roads replicated).

    ``shard_map``: every device runs the whole kernel on its own designs, with no collective
    at all (letting the SPMD partitioner split the batched ``expm`` instead inserted
    cross-device reductions that deadlocked XLA:CPU at a few thousand designs).
    """
    designs = PartitionSpec(distributed.AXIS)
    out = PartitionSpec(None, distributed.AXIS)

    def run(k_s, b_s, roads):
        return batch_metrics(scenario, k_s, b_s, roads, n_settle=n_settle, dtype=dtype,
                             unroll=unroll, kernel=kernel)

    mapped = jax.shard_map(run, mesh=mesh, in_specs=(designs, designs, PartitionSpec()),
                           out_specs=Metrics(*([out] * len(Metrics._fields))),
                           check_vma=False)
    return jax.jit(mapped, compiler_options=KERNEL_COMPILER_OPTIONS)


def _next_pow2(n: int) -> int:
    return 1 << max(0, int(n) - 1).bit_length()


def _chunk_shape(n_roads: int, n_designs: int, max_batch: int, per_device: int):
    """(roads, designs) of one compiled chunk: at most ``max_batch`` simulations if it can.

    Every padded road or design is a whole simulation of wasted work, so roads are padded
    only to the 2 that determinism needs (10 seeds padded to 16 once cost 38 % of the time),
    and a grid too big for one chunk is cut into equal chunks. Designs that all fit in one
    chunk are rounded up to one of 16 sizes per octave (≤ 12.5 % padding; a power of two, as
    before, wasted up to 50 %, e.g. 300 designs ran as 512), so that batches of nearby sizes
    still share one compilation. Designs come in whole ``per_device`` lanes.
    """
    road_chunk = max(2, _equal_part(n_roads, max(1, max_batch // per_device)))
    design_cap = max(per_device, max_batch // road_chunk // per_device * per_device)
    if n_designs <= design_cap:
        step = max(per_device, _next_pow2(n_designs) // 16)
        design_chunk = min(-(-n_designs // step) * step, design_cap)
    else:
        design_chunk = _equal_part(n_designs, design_cap)
    return road_chunk, -(-design_chunk // per_device) * per_device


def _equal_part(n: int, cap: int) -> int:
    """Size of each of the fewest equal parts (the last one padded) of n items, ≤ cap each."""
    return -(-n // -(-n // cap))


def _chunked(run, k_s, b_s, roads, max_batch: int, on_chunk=None, mesh=None) -> Metrics:
    """Apply ``run`` over (road, design) chunks of at most ``max_batch`` simulations.

    Every chunk has the same shape (the last is padded and trimmed), so one compilation serves
    all of them; chunks are concatenated back in order.
    """
    n_roads, n_designs = roads.shape[0], k_s.shape[0]
    # Determinism: XLA:CPU vectorizes the minor (design) axis and handles a remainder that is
    # not a multiple of the vector width with scalar code, whose rounding can differ in the
    # last bit (FMA contraction); a length-1 road axis is simplified away likewise. So every
    # chunk holds ≥ 2 roads and a multiple of LANES designs per device: then each simulation
    # takes the same instructions whatever the batch, chunking, order or device count.
    per_device = LANES * (1 if mesh is None else mesh.size)
    road_chunk, design_chunk = _chunk_shape(n_roads, n_designs, max_batch, per_device)
    k_s, b_s, roads = np.asarray(k_s), np.asarray(b_s), np.asarray(roads)
    rows = []
    for r0 in range(0, n_roads, road_chunk):
        rd = _pad(roads[r0 : r0 + road_chunk], road_chunk)
        cols = []
        for d0 in range(0, n_designs, design_chunk):
            ks = _pad(k_s[d0 : d0 + design_chunk], design_chunk)
            bs = _pad(b_s[d0 : d0 + design_chunk], design_chunk)
            if mesh is not None:
                spec = PartitionSpec(distributed.AXIS)
                ks, bs = (distributed.to_global(np.asarray(a), mesh, spec) for a in (ks, bs))
                rd = distributed.to_global(np.asarray(rd), mesh, PartitionSpec())
            out = [distributed.to_host(f) for f in run(ks, bs, rd)]
            n_r = min(road_chunk, n_roads - r0)
            n_d = min(design_chunk, n_designs - d0)
            cols.append(Metrics(*(f[:n_r, :n_d] for f in out)))
            if on_chunk is not None:
                on_chunk(n_r * n_d)
        rows.append(Metrics(*(np.concatenate(c, axis=1) for c in zip(*cols))))
    return Metrics(*(np.concatenate(r, axis=0) for r in zip(*rows)))


@partial(jax.jit, static_argnames=("scenario", "dtype"))
def _trajectory_batch(k_s, b_s, roads, *, scenario, dtype):
    coef = _coefficients(scenario, k_s, b_s, dtype)
    roads = roads.astype(dtype)
    shape = (roads.shape[0], k_s.shape[0])
    u_t = roads.T[:, :, None]
    xi0 = [-b * u_t[0] + jnp.zeros(shape, dtype) for b in coef.b1]

    def step(xi, u):
        return _advance(coef, xi, u), jnp.stack(_outputs(coef, xi, u), -1)

    _, ys = lax.scan(step, xi0, u_t)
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
    validate_design(k_s, b_s)
    _validate_seeds(seeds)
    validate_scenario(scenario, k_s)
    roads = road_lib.road_samples(scenario.road, seeds, scenario.speed, scenario.dt, dtype=dtype)
    ys = _trajectory_batch(
        jnp.asarray(k_s, dtype), jnp.asarray(b_s, dtype), roads, scenario=scenario, dtype=dtype
    )
    t = np.arange(roads.shape[1]) * scenario.dt
    return t, np.asarray(roads), np.asarray(jnp.moveaxis(ys, 0, 2))
