"""Sizes that the inputs fix, checked before anything is allocated.

Values that are valid one by one can be impossible together: a 10¹² m road at 30 m/s and
dt = 1 ms is 3·10¹³ time steps (past the int32 step counters of the kernels), a million seeds
of a million designs is a result table of 48 TB. Every check here is a pure function of the
sizes that raises a ``ValueError`` naming the quantity, its value and the limit, so that a
command refuses in one line what would otherwise end in an ``OverflowError``, a numpy
``_ArrayMemoryError`` or an abort deep inside XLA.

Two kinds of limit:

- **counts** (time steps, road samples and harmonics, array elements, generations) must fit
  in int32 (:data:`INT32_MAX`), the index type of the kernels and of XLA's loops;
- **memory** estimates (bytes that must be held at once) must fit in :func:`memory_limit`,
  the machine's physical memory (or the control group's limit when lower). The estimates are
  of what is allocated, with the temporaries named in each function; they are meant to refuse
  the impossible, not to promise that everything below the limit runs comfortably.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

__all__ = [
    "INT32_MAX",
    "check_count",
    "check_memory",
    "check_optimization",
    "check_response",
    "check_road",
    "check_road_output",
    "check_seed_range",
    "check_simulation",
    "check_simulation_table",
    "check_sweep",
    "check_trajectory",
    "memory_limit",
    "road_sizes",
]

INT32_MAX = 2**31 - 1
N_FIELDS = 6  # Metrics per simulation: acc, fdyn, travel RMS, fdyn max, lift-off, status
RESULT_BYTES = N_FIELDS * 8  # float64 on the host (status int32, counted as 8)
ROAD_BYTES_PER_SAMPLE = 16  # a road sample and the irfft's temporaries (12-13 B measured)
ROADS_AT_ONCE = 2  # a chunk holds at least 2 roads (simulate)
TABLE_ROW_BYTES = 2048  # one row of simulate's table as a Python dict, and its JSON text
SWEEP_BYTES = 5 * 8 + 4  # per simulation: five float64 metrics and an int32 status
SWEEP_POINT_BYTES = 30 * 8  # per grid point: the summary columns and their statistics
RESPONSE_BYTES = 1200 * 8 * 8  # per design: |H| on 1,200 frequencies, complex and its plot line
TRAJECTORY_BYTES = 12 * 8  # per time step: t, h and the outputs, and their plot line
HARMONIC_BYTES = 6 * 8  # per road harmonic (spectral method): frequency, amplitude, |H|² terms
# Per simulation and time step, float32, when simulate is differentiated (the lax.scan kernel's
# derivative, qcm_jax.kernel._scan_statistics with blocks): in reverse mode the carry once a
# checkpointed block of qcm_jax.kernel.GRAD_BLOCK steps and one block's steps. Measured on
# the paper's road, jax.jit(jax.grad) over 4,096 / 16,384 / 65,536 designs: VmHWM 0.72 / 0.98 /
# 1.96 GB, ~2.4 B a step (89 B when every step was kept); forward mode (jax.jvp) ~0.75 B.
# Doubled in float64.
GRAD_BYTES_PER_STEP = 4
JVP_BYTES_PER_STEP = 2


def _cgroup_limit() -> int | None:
    for path in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            text = Path(path).read_text().strip()
        except OSError:
            continue
        if text.isdigit():
            return int(text)
    return None


def memory_limit() -> int:
    """Bytes one run may hold: the physical memory, or the control group's limit if lower."""
    try:
        physical = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        physical = 0
    limits = [n for n in (physical, _cgroup_limit()) if n and n > 0]
    return min(limits) if limits else 2**63 - 1


def _gib(n_bytes: float) -> str:
    if n_bytes < 1024**3:
        return f"{n_bytes / 1024**2:,.1f} MiB"
    return f"{n_bytes / 1024**3:,.1f} GiB" if n_bytes < 2**70 else f"{n_bytes / 1024**3:.3g} GiB"


def _n(count: float) -> str:
    """A count for a message: 1,234,567 up to 10¹⁵, then 1.23e+20."""
    return f"{count:,.0f}" if abs(count) < 1e15 else f"{count:.3g}"


def check_count(quantity: str, value: float, limit: int = INT32_MAX, hint: str = "") -> None:
    """Refuse ``value`` (a count, possibly a float not yet rounded) above ``limit``."""
    if not value <= limit:  # NaN too
        shown = _n(value) if math.isfinite(value) else f"{value}"
        raise ValueError(f"{quantity} = {shown}: more than the limit {limit:,}"
                         + (f"; {hint}" if hint else ""))


def check_memory(what: str, n_bytes: float, hint: str = "") -> None:
    """Refuse holding ``n_bytes`` at once when it is more than :func:`memory_limit`."""
    limit = memory_limit()
    if not n_bytes <= limit:
        raise ValueError(f"{what}: needs {_gib(n_bytes)} of memory, more than this machine's "
                         f"{_gib(limit)}" + (f"; {hint}" if hint else ""))


def check_seed_range(first: int, count: int) -> None:
    """Road seeds S … S+N−1 must be below 2³² (``fold_in`` takes a uint32); checked before
    the seeds themselves are made (10¹² seeds would be an 8 TB array)."""
    check_count(f"last road seed S+N−1 (S = {first:,}, N = {count:,})",
                float(first) + float(count) - 1, limit=2**32 - 1,
                hint="seeds are 32-bit: lower the first seed or the number of seeds")


def _positive(*values) -> bool:
    return all(math.isfinite(float(v)) and float(v) > 0 for v in values)


def road_sizes(road, speed: float, dt: float) -> tuple[float, float]:
    """``(samples per road period M, harmonics N)`` as floats, without rounding to int (the
    rounding itself overflows for impossible inputs). M = L/(v·dt) (eq. 15 sampled at v·dt),
    N = n_max·L. ``(0, 0)`` where a value is not a finite number > 0: saying so is the
    validators' business (:func:`qcm_jax.road.validate_road`)."""
    if not _positive(road.length, road.n_max, speed, dt):
        return 0.0, 0.0
    samples = float(road.length) / (float(speed) * float(dt))
    return samples, float(road.n_max) * float(road.length)


def check_road(road, speed: float, dt: float, *, settle_time: float = 0.0,
               n_roads: int = ROADS_AT_ONCE, method: str = "time") -> None:
    """A road (and its lead-in) can be sampled and ``n_roads`` of them held at once.

    Args:
        road: a :class:`qcm_jax.road.RoadSpec` (``length`` m, ``n_max`` cycles/m).
        speed: m/s. dt: s. settle_time: s of lead-in (``transient = "discard"``), else 0.
        n_roads: roads synthesized at the same time.
        method: ``"spectral"`` samples no road: only its harmonics are checked (and that the
            sample count is a number at all: the road's length is rounded to whole samples).
    """
    samples, harmonics = road_sizes(road, speed, dt)
    if samples == 0.0 or not math.isfinite(float(settle_time)) or float(settle_time) < 0:
        return  # invalid one by one: for the validators to name
    shorter = "a shorter road length, a higher speed or a larger dt"
    hint = f"use {shorter}"
    check_count(f"road samples L/(v·dt) (length {road.length:g} m, speed {speed:g} m/s, "
                f"dt {dt:g} s)", samples, limit=INT32_MAX if method != "spectral" else 2**62,
                hint=hint)
    check_count(f"road harmonics n_max·L (n_max {road.n_max:g} cycles/m, length "
                f"{road.length:g} m)", harmonics, hint="use a shorter road length or a lower n_max")
    if method == "spectral":
        check_memory(f"{_n(harmonics)} road harmonics", harmonics * HARMONIC_BYTES,
                     hint="use a shorter road length or a lower n_max")
        return
    settle = float(settle_time) / float(dt)
    check_count(f"lead-in steps settle_time/dt ({settle_time:g} s / {dt:g} s)", settle,
                hint="use a shorter settle_time or a larger dt")
    check_count("time steps per simulation (road samples + lead-in)", samples + 1 + settle,
                hint=hint)
    check_memory(f"{n_roads:,} road(s) of {_n(samples)} samples",
                 n_roads * (samples + 1) * ROAD_BYTES_PER_SAMPLE,
                 hint=hint if n_roads <= ROADS_AT_ONCE else f"use fewer road seeds, or {shorter}")


def _settle_time(scenario) -> float:
    return float(scenario.settle_time) if scenario.transient == "discard" else 0.0


def check_simulation(scenario, n_seeds: int, n_designs: int,
                     roads_at_once: int | None = None, method: str = "time") -> None:
    """What :func:`qcm_jax.simulate.simulate` holds at once: one chunk of roads and the result
    table, ``n_seeds × n_designs`` simulations of :data:`N_FIELDS` fields. Call it before the
    seeds' roads or the table exist.

    Args:
        scenario: a :class:`qcm_jax.simulate.Scenario` (road, speed, dt, transient).
        n_seeds, n_designs: the table's size.
        roads_at_once: roads synthesized and held at the same time (a chunk's); default
            ``min(n_seeds, 2)``, the fewest a chunk holds.
        method: ``"time"`` or ``"spectral"`` (no road samples, see :func:`check_road`).

    Raises:
        ValueError: naming the quantity, its value and the limit.
    """
    if roads_at_once is None:
        roads_at_once = min(max(int(n_seeds), 1), ROADS_AT_ONCE)
    check_road(scenario.road, scenario.speed, scenario.dt, settle_time=_settle_time(scenario),
               n_roads=roads_at_once, method=method)
    n_sim = float(n_seeds) * float(n_designs)
    hint = "use fewer seeds or designs, or split the run"
    check_count(f"simulations (seeds × designs = {n_seeds:,} × {n_designs:,})", n_sim,
                hint=hint)
    check_memory(f"results of {_n(n_sim)} simulations", n_sim * RESULT_BYTES, hint=hint)


def check_derivative(n_simulations: int, n_steps: int, *, reverse: bool,
                     itemsize: int = 4) -> None:
    """Differentiating ``n_simulations`` of ``n_steps`` each at once fits in memory
    (:data:`GRAD_BYTES_PER_STEP` / :data:`JVP_BYTES_PER_STEP` per simulation and step)."""
    per_step = (GRAD_BYTES_PER_STEP if reverse else JVP_BYTES_PER_STEP) * itemsize / 4
    kind = "reverse-mode (jax.grad)" if reverse else "forward-mode (jax.jvp)"
    check_memory(f"the {kind} derivative of {n_simulations:,} simulations of {n_steps:,} steps",
                 float(n_simulations) * float(n_steps) * per_step,
                 hint="differentiate fewer designs or seeds at a time (a Python loop over "
                      "slices of them), or a shorter road")


def check_simulation_table(n_rows: int) -> None:
    """simulate's table (results.csv/.json, the printed table): one Python row per
    simulation, :data:`TABLE_ROW_BYTES` each."""
    check_memory(f"a table of {n_rows:,} rows (designs × seeds)", n_rows * TABLE_ROW_BYTES,
                 hint="use fewer seeds or designs, or use sweep (statistics over the seeds)")


def check_sweep(n_simulations: int, n_points: int) -> None:
    """A sweep's per-seed results (:data:`SWEEP_BYTES` per simulation) and its summary
    (:data:`SWEEP_POINT_BYTES` per grid point) held at once."""
    hint = "split it into several sweeps (e.g. ranges of f_ns) or use fewer seeds"
    check_count("grid simulations (speeds × road K × seeds × f_ns × ξ_s)", n_simulations,
                limit=2**53, hint=hint)
    check_memory(f"grid: per-seed results of {n_simulations:,} simulations",
                 float(n_simulations) * SWEEP_BYTES + float(n_points) * SWEEP_POINT_BYTES,
                 hint=hint)


def check_road_output(road, speed: float, dt: float, n_roads: int) -> None:
    """The road command's table: t, x and every road's samples, all held at once."""
    check_road(road, speed, dt, n_roads=min(max(int(n_roads), 1), ROADS_AT_ONCE))
    samples, _ = road_sizes(road, speed, dt)
    values = (samples + 1) * (2 + float(n_roads))
    check_count(f"road table cells ({n_roads:,} roads × {_n(samples + 1)} samples)", values,
                hint="use fewer seeds or K values, or a shorter road length")
    check_memory(f"road table of {n_roads:,} roads × {_n(samples + 1)} samples",
                 values * (8 + ROAD_BYTES_PER_SAMPLE),
                 hint="use fewer seeds or K values, or a shorter road length")


def check_trajectory(scenario, n_designs: int = 1, n_seeds: int = 1) -> None:
    """wheel-load: the whole time history of ``n_seeds × n_designs`` simulations."""
    check_simulation(scenario, n_seeds, n_designs)
    samples, _ = road_sizes(scenario.road, scenario.speed, scenario.dt)
    steps = samples + 1 + float(_settle_time(scenario)) / float(scenario.dt)
    check_memory(f"time history of {_n(steps)} steps",
                 steps * float(n_designs) * float(n_seeds) * TRAJECTORY_BYTES,
                 hint="use a shorter road length or a larger dt")


def check_response(n_designs: int) -> None:
    """response: |H(f)| of every design and its plotted curves."""
    check_memory(f"frequency responses of {n_designs:,} designs", n_designs * RESPONSE_BYTES,
                 hint="draw fewer designs")


def check_optimization(scenario, pop_size: int, n_generations: int, n_seeds: int,
                       grid: tuple[int, int] | None = None, method: str = "time") -> None:
    """optimize: every road held at once (the compiled generations drive the population over
    all of them), parents and offspring simulated together, the reference grid sweep."""
    check_count("generations", n_generations, hint="the generation counter is int32")
    check_count("population size", pop_size, limit=INT32_MAX // 2,
                hint="parents and offspring together are indexed in int32")
    samples, _ = road_sizes(scenario.road, scenario.speed, scenario.dt)
    steps = samples + 1 + _settle_time(scenario) / float(scenario.dt)
    check_simulation(scenario, n_seeds, 2 * pop_size, method=method)
    if method == "spectral":  # no road is sampled
        if grid is not None:
            check_simulation(scenario, n_seeds, int(grid[0]) * int(grid[1]), method=method)
        return
    check_count(f"road samples of all seeds ({n_seeds:,} × {_n(steps)})",
                float(n_seeds) * steps, hint="use fewer seeds or a shorter road length")
    check_memory(f"{n_seeds:,} roads of {_n(steps)} samples held at once",
                 float(n_seeds) * steps * 8, hint="use fewer seeds or a shorter road length")
    if grid is not None:
        check_simulation(scenario, n_seeds, int(grid[0]) * int(grid[1]))
