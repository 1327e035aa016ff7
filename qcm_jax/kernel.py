"""The time-domain kernel as pure functions of lanes: the exact recurrence, its packed
coefficients, and the two loops that run it (``lax.scan`` and the native CPU kernel).

A batch is a set of *lanes*, one per simulation, each with its own design (k_s, b_s), its own
vehicle and its own road; a SIMD vector of lanes is filled whatever the mix, so one design over
many roads (Monte Carlo) is as dense as many designs over one road. The physics is data: the
kernel's compiled program depends only on the dtype, the hold, the comfort weighting and the
bucketed number of samples, never on a mass, a stiffness, a road roughness or a time step, and
:func:`lane_metrics` is a pure function that ``jax.jit``, ``jax.vmap``, ``jax.grad`` and
``jax.jvp`` compose with. The scan carries the state and running sums (Σy², max|F_dyn|,
lift-off count), so RMS values need no stored trajectory.

Layout (the performance-critical choice): the state is a Python list of n arrays, one per state
component, each shaped ``(n_lanes,)``; the recurrence is written out component by component at
trace time, so XLA sees plain fused elementwise arithmetic rather than a batched 4×4 matrix
product. Structurally zero output coefficients are skipped.

The FOH recurrence x_{k+1} = A_d x_k + B_0 u_k + B_1 u_{k+1} (see :mod:`qcm_jax.discretize`)
is run in the shifted state ξ_k = x_k − B_1 u_k, for which ξ_{k+1} = A_d ξ_k + (A_d B_1 + B_0) u_k
and y_k = C ξ_k + (C B_1 + D) u_k: one input sample per step, the same arithmetic.

A tyre damper c_p makes the road's velocity an input (the tyre sees h + τ ḣ, τ = c_p/k_p; see
:mod:`qcm_jax.vehicle`). The road is piecewise linear (FOH), so ḣ is (u_{k+1} − u_k)/dt on each
interval and the recurrence stays exact: B_0 and B_1 absorb ∓(τ/dt) Γ_1, Γ_1 = B_0 + B_1 the ZOH
input matrix. The output F_dyn jumps at every sample with ḣ; F_dyn_k is the mean of its left and
right limits, i.e. ḣ_k = (u_{k+1} − u_{k−1}) / 2dt, the central difference (second order in dt,
as the rest of the sampled statistics; a one-sided limit would lag ż_p by dt/2 and put ~1 % on
F_dyn's RMS at dt = 1 ms). Ends: before t = 0 the road does not move (u_{−1} = u_0); after the
last measured sample it keeps its last slope (u_{k+1} = 2u_k − u_{k−1}). F_dyn_k thus gains
c_p/(2dt)·(u_{k+1} − u_{k−1}); with c_p = 0 that is an exact zero and the native kernel skips it.

On a CPU the same recurrence normally runs as the compiled custom call of :mod:`qcm_jax.native`
(``_packed_statistics``: state in registers, a thread per core, ~6× faster), which performs
these operations in this order and so gives bit-identical results; the scan
(:func:`_scan_statistics`) runs on other backends and without a C++ compiler, and both
kernels take their derivatives from one rule (the scan in checkpointed blocks).

:mod:`qcm_jax.simulate` is the driver around these functions (lanes, chunks, roads,
compiled programs); nothing here touches the host.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from qcm_jax import native, weighting
from qcm_jax.discretize import discretize
from qcm_jax.types import (
    LANES,
    STATUS_NONFINITE,
    STATUS_OK,
    Metrics,
    Scenario,
    Vehicle,
)
from qcm_jax.vehicle import state_space

__all__ = ["GRAD_BLOCK", "plant", "lane_metrics", "lane_coefficients", "lane_statistics",
           "batch_metrics"]

# Steps per checkpointed block of the derivative's scan (:func:`_scan_statistics`).
GRAD_BLOCK = 128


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
    C2 = xp.concatenate(
        [acc_w, xp.concatenate([C[..., 1:, :], xp.zeros(batch + (2, nw), A.dtype)], -1)], -2)
    return A2, B2, C2, D


class _Coefficients(NamedTuple):
    """Per-lane recurrence coefficients, each ``(n_lanes,)``, nested lists by index."""

    a: list  # a[i][j]: A_d
    g: list  # g[i]: A_d B_1 + B_0
    b1: list  # b1[i]: B_1 (to start from x_0 = 0: ξ_0 = −B_1 u_0)
    c: list  # c[m][j]: C, None where structurally zero
    du: list  # du[m]: C B_1 + D
    dv: jax.Array  # F_dyn's coefficient of u_{k+1} − u_{k−1}: c_p/(2 dt)


_FDYN = 1  # F_dyn's row among the outputs [z̈_s, F_dyn, travel]


def _c_structure(comfort: str) -> np.ndarray:
    """Where C is nonzero: it does not depend on the values, so read it from a probe (with a
    tyre damper: its −c_p ż_p term is structure even where c_p happens to be 0)."""
    _, _, c_probe, _ = plant(Vehicle(tyre_damping=1.0), np.ones(1), np.ones(1), comfort, xp=np)
    return c_probe[0] != 0


def _c_masks(comfort: str) -> tuple[int, int]:
    """``(c_mask, damper_mask)``: bit m·n + j set where C[m, j] is structurally nonzero, and
    where it is nonzero only because of the tyre damper (skipped by the native kernel for a
    vector of undamped lanes, whose term is an exact zero)."""
    with_damper = _c_structure(comfort).ravel()
    _, _, c_bare, _ = plant(Vehicle(), np.ones(1), np.ones(1), comfort, xp=np)
    damper_only = with_damper & ~(c_bare[0] != 0).ravel()

    def bits(flags):
        return sum(1 << i for i, nz in enumerate(flags) if nz)

    return bits(with_damper), bits(damper_only)


class _Recurrence(NamedTuple):
    """:class:`_Coefficients` as arrays, the lanes first: ``a (L, n, n)``, ``g (L, n)``,
    ``b1 (L, n)``, ``c (L, m, n)`` (structural zeros exact), ``du (L, m)``, ``dv (L,)``."""

    a: jax.Array
    g: jax.Array
    b1: jax.Array
    c: jax.Array
    du: jax.Array
    dv: jax.Array


def _recurrence(vehicle: Vehicle, k_s, b_s, dt, *, hold: str, comfort: str,
                dtype) -> _Recurrence:
    """The exact discrete recurrence of each lane, from its vehicle, design and ``dt`` (s).

    Every argument may be traced: ``vehicle``'s fields and ``k_s``, ``b_s`` broadcast to the
    lanes' shape ``(n_lanes,)``; ``dt`` is a scalar.
    """
    A, B, C, D = plant(vehicle, k_s, b_s, comfort)
    A = A.astype(dtype)
    dt = jnp.asarray(dt, dtype)
    disc = discretize(A, B.astype(dtype), dt, hold)
    # The tyre damper's road velocity (module docstring): r = τ/dt, Γ_1 = B_0 + B_1.
    r = (jnp.asarray(vehicle.tyre_damping, dtype) / jnp.asarray(vehicle.tyre_stiffness, dtype)
         / dt)[:, None, None]
    gamma1 = disc.b0 + disc.b1
    b0, b1 = disc.b0 - r * gamma1, disc.b1 + r * gamma1
    if hold == "zoh":  # a held road has no velocity between samples: no tyre damper
        b0 = jnp.where(r == 0, disc.b0, jnp.nan)
        b1 = disc.b1
    g = (disc.a @ b1 + b0)[..., 0]
    C = C.astype(dtype)
    D = D.astype(dtype)
    du = (C @ b1)[..., 0] + D[..., 0]
    c = jnp.where(_c_structure(comfort), C, jnp.zeros((), dtype))
    return _Recurrence(disc.a, g, b1[..., 0], c, du, 0.5 * r[:, 0, 0] * D[:, _FDYN, 0])


def _coefficients(vehicle: Vehicle, k_s, b_s, dt, *, hold: str, comfort: str,
                  dtype) -> _Coefficients:
    """:func:`_recurrence` as per-lane ``(n_lanes,)`` fields, nested lists by index (what the
    ``lax.scan`` kernel and the trajectories step with)."""
    rec = _recurrence(vehicle, k_s, b_s, dt, hold=hold, comfort=comfort, dtype=dtype)
    nonzero = _c_structure(comfort)
    n, m = rec.a.shape[-1], rec.c.shape[1]
    return _Coefficients(
        a=[[rec.a[:, i, j] for j in range(n)] for i in range(n)],
        g=[rec.g[:, i] for i in range(n)],
        b1=[rec.b1[:, i] for i in range(n)],
        c=[[rec.c[:, k, j] if nonzero[k, j] else None for j in range(n)] for k in range(m)],
        du=[rec.du[:, k] for k in range(m)],
        dv=rec.dv,
    )


def _outputs(coef: _Coefficients, xi, u, u_prev, u_next, *, damper: bool = True):
    """The outputs [z̈_s, F_dyn, travel] at sample k from ξ_k and u_{k−1}, u_k, u_{k+1}
    (``damper=False``: without F_dyn's tyre-damper term, which then needs neither)."""
    ys = []
    for m, (c_row, du) in enumerate(zip(coef.c, coef.du)):
        y = du * u
        for c, x in zip(c_row, xi):
            if c is not None:
                y = y + c * x
        if damper and m == _FDYN:  # last: for an undamped tyre an exact zero
            y = y + coef.dv * (u_next - u_prev)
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


def _lanes_vehicle(vehicle: Vehicle, shape, dtype, *, xp=jnp) -> Vehicle:
    """``vehicle`` with every field an array of ``shape`` (F_stat resolved: no ``None`` leaf,
    so every vehicle has the same tree structure and shares the compiled program);
    ``xp=np``: host arrays (the driver's, which are cut into blocks on the host)."""
    def full(x):
        return xp.broadcast_to(xp.asarray(x, dtype), shape)

    return Vehicle(full(vehicle.sprung_mass), full(vehicle.unsprung_mass),
                   full(vehicle.tyre_stiffness), full(vehicle.g), full(vehicle.static_load),
                   full(vehicle.tyre_damping))


def lane_metrics(vehicle: Vehicle, k_s, b_s, road_of, roads, sizes, dt, *, hold: str = "foh",
                 comfort: str = "unweighted", dtype=np.float32, kernel: str | None = None,
                 unroll: int = 1, system=None) -> Metrics:
    """The kernel as a pure, traceable function: one simulation per lane.

    Args:
        vehicle: :class:`~qcm_jax.types.Vehicle` whose fields broadcast to ``(n_lanes,)``.
        k_s, b_s: ``(n_lanes,)`` N/m and N·s/m.
        road_of: ``(n_lanes,)`` int32, the row of ``roads`` each lane drives.
        roads: ``(n_roads, T)`` input sequences (from :func:`drive`; may be longer than used).
        sizes: ``(2,)`` int32 (n_settle, n_valid): the first n_settle samples advance the state
            without being measured, samples from n_valid on are ignored.
        dt: time step, s (traced or not).
        hold, comfort, dtype: the static structure. unroll: ``lax.scan`` unroll factor.
        kernel: ``"native"``, ``"scan"``, ``"auto"`` or None (``$QCM_JAX_KERNEL``, default
            auto); see :mod:`qcm_jax.native`. Both give bit-identical results on CPU, and both
            are differentiable (the native one takes its derivatives from the scan).
        system: optional ``(n_lanes,)`` int: lane l runs system ``system[l]``, and
            ``vehicle``, ``k_s``, ``b_s`` (``(n_systems,)``) describe the distinct systems,
            each discretized once however many roads it drives (the numbers of one system per
            lane, bit for bit). None: one system per lane.

    Returns:
        :class:`Metrics`, each field ``(n_lanes,)``. Lanes are padded to whole SIMD vectors
        inside, so a lane's result never depends on how many lanes there are.
    """
    n = jnp.shape(k_s if system is None else system)[0]
    pad = -n % LANES
    pack = lane_coefficients(vehicle, k_s, b_s, dt, hold=hold, comfort=comfort, dtype=dtype)
    road_of = jnp.broadcast_to(jnp.asarray(road_of, jnp.int32), (n,))
    road_of = jnp.pad(road_of, (0, pad), mode="edge") if pad else road_of
    if system is not None:
        system = jnp.asarray(system, jnp.int32)
        system = jnp.pad(system, (0, pad), mode="edge") if pad else system
    m = lane_statistics(pack, roads, road_of, sizes, system, comfort=comfort, dtype=dtype,
                        kernel=kernel, unroll=unroll)
    return Metrics(*(x[:n] for x in m))


def lane_coefficients(vehicle: Vehicle, k_s, b_s, dt, *, hold: str = "foh",
                      comfort: str = "unweighted", dtype=np.float32):
    """The first half of :func:`lane_metrics`: each lane's exact recurrence, packed.

    Returns:
        ``(K, n_pad)``: the rows of :func:`_pack` (A_d, A_d B_1 + B_0, B_1, C, C B_1 + D,
        F_dyn's coefficient of u_{k+1} − u_{k−1}, F_stat) for the lanes padded (copies of the
        last) to whole SIMD vectors.
    """
    dtype = np.dtype(dtype)
    k_s = jnp.asarray(k_s, dtype)
    n = k_s.shape[0]
    pad = -n % LANES

    def lanes(x):
        x = jnp.broadcast_to(jnp.asarray(x, dtype), (n,))
        return jnp.pad(x, (0, pad), mode="edge") if pad else x

    veh = _lanes_vehicle(Vehicle(*(lanes(f) for f in _lanes_vehicle(vehicle, (n,), dtype))),
                         (n + pad,), dtype)
    # Opaque to XLA's simplifier: a vehicle that is a compile-time constant or a scalar shared
    # by every lane (inside a user's jit or vmap) would otherwise be folded into the
    # arithmetic differently than per-lane data (divisions by reciprocals, dots with known
    # zeros), and change the last bits. Every context computes the same thing.
    veh, k_s, b_s, dt = lax.optimization_barrier(
        (veh, lanes(k_s), lanes(b_s), jnp.asarray(dt, dtype)))
    rec = _recurrence(veh, k_s, b_s, dt, hold=hold, comfort=comfort, dtype=dtype)
    return _pack(rec, veh.static_force)


def lane_statistics(pack, roads, road_of, sizes, system=None, *, comfort: str = "unweighted",
                    dtype=np.float32, kernel: str | None = None, unroll: int = 1) -> Metrics:
    """The second half of :func:`lane_metrics`: run the packed lanes over their roads.

    ``pack (K, n_systems)`` from :func:`lane_coefficients`, ``road_of (n_pad,)`` and
    ``system (n_pad,)`` int32, the column of ``pack`` each lane runs (None: lane l runs
    column l); fields ``(n_pad,)``. The native kernel reads each lane's column where it is;
    the scan gathers them first (the same numbers).
    """
    dtype = np.dtype(dtype)
    nonzero = _c_structure(comfort)
    n_states, n_outputs = nonzero.shape[1], nonzero.shape[0]
    mask, damper_mask = _c_masks(comfort)
    roads = jnp.asarray(roads).astype(dtype)
    sizes = lax.optimization_barrier(jnp.asarray(sizes, jnp.int32))  # a count, never a constant
    system = (jnp.arange(pack.shape[1], dtype=jnp.int32) if system is None
              else jnp.asarray(system, jnp.int32))
    stats = _packed_statistics(pack, roads, road_of, sizes, system,
                               (n_states, n_outputs, mask, damper_mask, native.resolve(kernel),
                                unroll))
    sums, (fmax, lift, tmax) = tuple(stats[:n_outputs]), stats[n_outputs:]
    # A count per lane behind a barrier: XLA divides by a broadcast scalar as a multiplication
    # by its reciprocal, in some programs and not others; this is an IEEE division everywhere.
    count = lax.optimization_barrier(
        jnp.broadcast_to((sizes[1] - sizes[0]).astype(dtype), fmax.shape))
    acc, fdyn, travel = (jnp.sqrt(s / count) for s in sums)
    finite = (jnp.isfinite(acc) & jnp.isfinite(fdyn) & jnp.isfinite(travel)
              & jnp.isfinite(fmax) & jnp.isfinite(tmax))
    status = jnp.where(finite, STATUS_OK, STATUS_NONFINITE).astype(jnp.int32)
    return Metrics(acc, fdyn, travel, fmax, tmax, lift / count, status)


def _lane_rows(pack, roads, road_of, sizes, system=None, **static) -> jax.Array:
    """:func:`lane_statistics` as one ``(7, n_pad)`` array, a row per :class:`Metrics` field
    in its order (``status`` as a number of the float dtype: a small integer, exact).

    What the driver compiles per chunk shape: one fused kernel after the time loop and one
    transfer, where seven fields were seven kernels (XLA:CPU compiles each as its own LLVM
    module: ~0.06 against ~0.12 s a shape). :func:`_rows_metrics` turns it back into fields.
    """
    m = lane_statistics(pack, roads, road_of, sizes, system, **static)
    return jnp.stack([*m[:-1], m.status.astype(m.acc_rms.dtype)])


def _rows_metrics(rows: np.ndarray) -> Metrics:
    """:func:`_lane_rows`' table (numpy ``(7, n)``) as :class:`Metrics` of ``(n,)`` fields."""
    return Metrics(*rows[:-1], rows[-1].astype(np.int32))


def batch_metrics(scenario: Scenario, k_s, b_s, roads, *, n_settle: int = 0,
                  dtype=np.float32, unroll: int = 1, kernel: str | None = None) -> Metrics:
    """Every design over every road, ``(n_roads, n_designs)`` fields: :func:`lane_metrics` on
    the grid's lanes (road major), traceable (the optimizer calls it inside its own jit).

    ``scenario``'s vehicle and ``dt`` may be traced; ``roads`` are :func:`drive`'s sequences.
    """
    n_roads, n_designs = roads.shape[0], jnp.shape(k_s)[0]
    road_of = jnp.repeat(jnp.arange(n_roads, dtype=jnp.int32), n_designs)
    sizes = jnp.array([n_settle, roads.shape[1]], jnp.int32)
    m = lane_metrics(scenario.vehicle, jnp.tile(jnp.asarray(k_s), n_roads),
                     jnp.tile(jnp.asarray(b_s), n_roads), road_of, roads, sizes, scenario.dt,
                     hold=scenario.hold, comfort=scenario.comfort, dtype=dtype, kernel=kernel,
                     unroll=unroll)
    return Metrics(*(f.reshape(n_roads, n_designs) for f in m))


def _scan_statistics(coef: _Coefficients, f_static, roads, road_of, sizes, unroll: int = 1,
                     damper_mask: int = 0, block: int = 0):
    """(Σy² per output, max|F_dyn|, lift-off count, max|travel|), each ``(n_lanes,)``, by
    lax.scan.

    Samples outside [n_settle, n_valid) are selected away (not added as zeros), so the sums
    are those of the measured samples exactly, whatever the length of ``roads``. Two scans
    behind one ``lax.cond``, as the native kernel's two paths: with a tyre damper in any lane,
    the damper's terms (C's entries in ``damper_mask`` and F_dyn's u_{k+1} − u_{k−1} term, exact
    zeros for undamped lanes); without, the undamped recurrence alone (no lookahead sample and
    no extra carry: the paper's case runs as fast as before the damper existed).

    ``block > 0``: the steps run as blocks of ``block`` steps, each block under
    ``jax.checkpoint`` (the derivative's scan: reverse mode then keeps the carry once a block
    and recomputes a block's steps in the backward pass, where it kept every step's values:
    ~90 B per simulation and step), and the lanes read each step's road samples as it runs
    (no ``(T, n_lanes)`` copy of their roads). The same steps in the same order: the same
    values. The steps past the end of the last block are not measured (t ≥ n_valid).
    """
    dtype = roads.dtype
    n_settle, n_valid = sizes[0], sizes[1]
    n_t = roads.shape[1]
    if block:  # a step's samples gathered as it runs: nothing of (T, n_lanes) is held
        u0 = jnp.take(roads[:, 0], road_of)
    else:
        u_t = jnp.take(roads, road_of, axis=0).T  # (T, n_lanes): each lane's own sequence
        u0 = u_t[0]
    xi0 = [-b * u0 for b in coef.b1]
    threshold = -f_static
    zeros = jnp.zeros(road_of.shape, dtype)
    n = len(coef.a)
    bare = coef._replace(c=[[None if damper_mask >> (m * n + j) & 1 else c
                             for j, c in enumerate(row)] for m, row in enumerate(coef.c)])

    def run(step, init, lookahead: bool):
        """The carry after every step of ``step(carry, (u_t, t, u_{t+1} or None))``, where
        u_{t+1} is the sample after (the last one again at the end; ``lookahead`` only)."""
        if not block:
            def one(carry, inp):
                u, t = inp
                after = _next_sample(u_t, t) if lookahead else None
                return step(carry, (u, t, after))

            steps = jnp.arange(n_t, dtype=jnp.int32)
            return lax.scan(one, init, (u_t, steps), unroll=unroll)[0]

        def one(carry, inp):  # a step's road columns, (n_roads,) each, read by the lanes
            col, col_after, t = inp
            after = jnp.take(col_after, road_of) if lookahead else None
            return step(carry, (jnp.take(col, road_of), t, after))

        n_blocks = -(-n_t // block)
        pad = ((0, n_blocks * block - n_t), (0, 0))
        cols = roads.T  # (T, n_roads): the scan's inputs, so a derivative of the roads is one too
        inputs = (jnp.pad(cols, pad), jnp.pad(jnp.concatenate([cols[1:], cols[-1:]]), pad),
                  jnp.arange(n_blocks * block, dtype=jnp.int32))
        inputs = tuple(x.reshape((n_blocks, block) + x.shape[1:]) for x in inputs)
        one_block = jax.checkpoint(lambda carry, xs: lax.scan(one, carry, xs, unroll=unroll)[0])
        return lax.scan(lambda carry, xs: (one_block(carry, xs), None), init, inputs)[0]

    def measure(carry, on, acc, fdyn, travel):
        sums, fmax, lift, tmax = carry
        sums = tuple(jnp.where(on, s + y * y, s) for s, y in zip(sums, (acc, fdyn, travel)))
        fmax = jnp.where(on, jnp.maximum(fmax, jnp.abs(fdyn)), fmax)
        lift = jnp.where(on, lift + (fdyn < threshold).astype(dtype), lift)
        tmax = jnp.where(on, jnp.maximum(tmax, jnp.abs(travel)), tmax)
        return sums, fmax, lift, tmax

    def damped():
        def step(carry, inp):
            xi, u_prev, stats = carry
            u, t, after = inp
            on = (t >= n_settle) & (t < n_valid)
            u_next = _sample_after(after, t, u_prev, u, n_valid)
            stats = measure(stats, on, *_outputs(coef, xi, u, u_prev, u_next))
            return (_advance(coef, xi, u), u, stats), None

        init = (xi0, u0, ((zeros, zeros, zeros), zeros, zeros, zeros))
        return run(step, init, lookahead=True)[2]

    def undamped():
        def step(carry, inp):
            xi, stats = carry
            u, t, _ = inp
            on = (t >= n_settle) & (t < n_valid)
            stats = measure(stats, on, *_outputs(bare, xi, u, None, None, damper=False))
            return (_advance(coef, xi, u), stats), None

        init = (xi0, ((zeros, zeros, zeros), zeros, zeros, zeros))
        return run(step, init, lookahead=False)[1]

    if not damper_mask or block:
        # The derivative's scan (block > 0) always runs the damped recurrence: for undamped
        # lanes its extra terms are exact zeros (the same values), and a lax.cond on a
        # predicate that jax.vmap maps cannot be transposed inside a custom_jvp rule in this
        # JAX (jax.grad of a vmapped simulate failed: "Transpose rule ... stop_gradient").
        return damped()
    terms = [coef.dv] + [c for m, row in enumerate(coef.c) for j, c in enumerate(row)
                         if damper_mask >> (m * n + j) & 1]
    any_damper = jnp.any(jnp.stack([t != 0 for t in terms]))
    return lax.cond(any_damper, damped, undamped)


def _next_sample(u_t, t):
    """Row t + 1 of ``u_t (T, ...)`` (row T − 1 at the end), read in place: an index, not a
    shifted copy."""
    return lax.dynamic_index_in_dim(u_t, jnp.minimum(t + 1, u_t.shape[0] - 1), keepdims=False)


def _sample_after(after, t, u_prev, u, n_valid):
    """u_{t+1} where it is a measured sample (t + 1 < n_valid; ``after`` is the road's sample
    t + 1, read in place), else the road's last slope: 2u_t − u_{t−1} (written
    (u + u) − u_prev, as the native kernel does)."""
    return jnp.where(t + 1 < n_valid, after, (u + u) - u_prev)


def _pack(rec: _Recurrence, f_static):
    """``(K, n_lanes)`` rows in the native kernel's order: A_d (row major), g, B_1, C (row
    major, structural zeros included), C B_1 + D, dv, F_stat. One transpose of the lanes'
    arrays (slicing them into K rows and stacking those was K kernels of their own)."""
    lanes = rec.a.shape[0]
    return jnp.concatenate([rec.a.reshape(lanes, -1), rec.g, rec.b1, rec.c.reshape(lanes, -1),
                            rec.du, rec.dv[:, None], f_static[:, None]], axis=1).T


def _unpack(pack, n: int, m: int, mask: int):
    """Inverse of :func:`_pack`: ``(coefficients, f_static)``."""
    rows = list(pack)
    a, rows = rows[: n * n], rows[n * n :]
    g, b1, rows = rows[:n], rows[n : 2 * n], rows[2 * n :]
    c, du, dv, f_static = rows[: m * n], rows[m * n : m * n + m], rows[m * n + m], rows[-1]
    c = [ci if mask >> i & 1 else None for i, ci in enumerate(c)]
    coef = _Coefficients(a=[a[i * n : (i + 1) * n] for i in range(n)], g=g, b1=b1,
                         c=[c[j * n : (j + 1) * n] for j in range(m)], du=du, dv=dv)
    return coef, f_static


@partial(jax.custom_jvp, nondiff_argnums=(5,))
def _packed_statistics(pack, roads, road_of, sizes, system, static):
    """The statistics ``(m + 3, n_lanes)`` of the packed lanes by either kernel
    (``static = (n, m, c_mask, damper_mask, kernel, unroll)``); their derivatives always by
    the rule below. Under jax.vmap the mapped axis comes first (:func:`_mapped_first`)."""
    n, m, mask, damper_mask, kernel, unroll = static
    if kernel == "native":
        return _mapped_first(native.recurrence(pack, roads, road_of, sizes, system,
                                               n_states=n, n_outputs=m, c_mask=mask,
                                               damper_mask=damper_mask))
    coef, f_static = _unpack(pack[:, system], n, m, mask)
    sums, fmax, lift, tmax = _scan_statistics(coef, f_static, roads, road_of, sizes, unroll,
                                              damper_mask)
    return _mapped_first(jnp.stack([*sums, fmax, lift, tmax]))


@_packed_statistics.defjvp
def _packed_statistics_jvp(static, primals, tangents):
    """Values and derivatives of the same arithmetic, through the ``lax.scan`` kernel in
    checkpointed blocks, damped recurrence (its values equal either kernel's bit for bit, so
    they are not computed a second time). One rule for both kernels: the derivative with
    respect to a tyre damper at c_p = 0 is that of the damped terms (the forward pass's
    ``lax.cond`` takes the undamped recurrence there, whose derivative lacks them: d/dc_p of
    the paper's car was 0.15 % off). The integer inputs (road rows, step counts, systems)
    have no derivative."""
    n, m, mask, damper_mask, _, _ = static
    pack, roads, road_of, sizes, system = primals

    def scan(pack, roads):
        coef, f_static = _unpack(pack[:, system], n, m, mask)
        sums, fmax, lift, tmax = _scan_statistics(coef, f_static, roads, road_of, sizes,
                                                  damper_mask=damper_mask, block=GRAD_BLOCK)
        return jnp.stack([*sums, fmax, lift, tmax])

    return tuple(_mapped_first(x) for x in jax.jvp(scan, (pack, roads), tangents[:2]))


def _mapped_first(x):
    """``x`` itself; under ``jax.vmap`` with its mapped axis moved to the front (the flat
    reshape and back are not no-ops, so their batching rule runs): the same numbers.

    JAX takes a custom_jvp rule's batched outputs to be mapped on the axis the batched
    primal's are, whatever axis the rule's own arithmetic left them on (jax.grad of a
    vmapped simulate failed with a shape error: the rule's on axis 1, the native call's on
    0). Both put on axis 0, they agree."""
    return x.reshape(-1).reshape(x.shape)
