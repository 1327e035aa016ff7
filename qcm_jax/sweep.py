"""Grids of designs over many roads: labelled per-seed results and Monte Carlo statistics.

A sweep is the full grid speed × road K × road seed × f_ns × ξ_s. Each (speed, K) cell is one
batched call of :func:`qcm_jax.simulate.simulate` (designs × seeds at once, chunked to bound
memory); the result keeps every per-seed value with named axes, so statistics can be taken
over the seeds and checked against them.
"""

from __future__ import annotations

import warnings
from typing import NamedTuple

import numpy as np

from qcm_jax import criteria
from qcm_jax.simulate import STATUS_OK, Scenario, simulate, validate_scenario
from qcm_jax.vehicle import stiffness_damping, validate_design

__all__ = [
    "METRICS",
    "STATISTICS",
    "SweepResult",
    "check_grid_size",
    "from_npz_arrays",
    "run_sweep",
    "summarize",
    "summary_columns",
    "to_npz_arrays",
]

DIMS = ("speed", "road_k", "seed", "f_ns", "xi")
METRICS = ("acc_rms", "fdyn_rms", "travel_rms", "fdyn_max", "liftoff_fraction")
STATISTICS = ("mean", "std", "p05", "p50", "p95")
MAX_RESULT_BYTES = 4 * 1024**3  # per-seed results kept in memory


class SweepResult(NamedTuple):
    """Per-seed results with named axes.

    Attributes:
        dims: axis names, ``("speed", "road_k", "seed", "f_ns", "xi")``.
        coords: ``{dim: 1-D array}`` coordinates (m/s, K, seed, Hz, -).
        values: ``{metric: array}`` of shape ``(n_speed, n_k, n_seed, n_fn, n_xi)``; metrics are
            :data:`METRICS` (m/s², N, m, N, fraction). NaN where a simulation failed.
        status: same shape, int; 0 = ok.
        k_s, b_s: ``(n_fn, n_xi)`` design coordinates in N/m and N·s/m.
        static_force: F_stat in N (for the safety margin).
    """

    dims: tuple
    coords: dict
    values: dict
    status: np.ndarray
    k_s: np.ndarray
    b_s: np.ndarray
    static_force: float

    @property
    def shape(self) -> tuple:
        return tuple(len(self.coords[d]) for d in self.dims)

    def n_failed(self) -> np.ndarray:
        """Failed simulations per grid point, ``(n_speed, n_k, n_fn, n_xi)``."""
        return (self.status != STATUS_OK).sum(axis=2)


def check_grid_size(n_simulations: int, n_seeds: int) -> None:
    """Refuse a grid whose per-seed results could not be held in memory, saying how to split."""
    need = n_simulations * (len(METRICS) * 8 + 4)
    if need > MAX_RESULT_BYTES:
        raise ValueError(
            f"grid: {n_simulations:,} simulations need {need / 1024**3:.1f} GiB for their "
            f"per-seed results (limit {MAX_RESULT_BYTES / 1024**3:.0f} GiB); split it into "
            f"several sweeps (e.g. ranges of --fn) or use fewer --seeds than {n_seeds}"
        )


def run_sweep(
    scenario: Scenario,
    fn_hz,
    xi,
    seeds,
    *,
    speeds=None,
    road_ks=None,
    method: str = "time",
    dtype=np.float32,
    max_batch: int | None = None,
    devices=None,
    on_chunk=None,
) -> SweepResult:
    """Simulate the grid speeds × road_ks × seeds × fn_hz × xi.

    Args:
        scenario: the base scenario (its speed and road K are used when ``speeds`` /
            ``road_ks`` are None).
        fn_hz: ``(n_fn,)`` natural frequencies, Hz (0 allowed: no suspension).
        xi: ``(n_xi,)`` damping ratios > 0.
        seeds: ``(n_seed,)`` road seeds.
        speeds: ``(n_speed,)`` m/s. road_ks: ``(n_k,)`` eq. 15 K values.
        method, dtype, max_batch, on_chunk, devices: as :func:`qcm_jax.simulate.simulate`.

    Returns:
        :class:`SweepResult`.
    """
    from qcm_jax.road import road_k

    fn_hz = np.atleast_1d(np.asarray(fn_hz, np.float64))
    xi = np.atleast_1d(np.asarray(xi, np.float64))
    seeds = np.atleast_1d(np.asarray(seeds))
    speeds = np.atleast_1d(np.asarray(
        [scenario.speed] if speeds is None or len(speeds) == 0 else speeds, np.float64))
    road_ks = np.atleast_1d(np.asarray(
        [road_k(scenario.road)] if road_ks is None or len(road_ks) == 0 else road_ks, np.float64))
    for name, arr in (("fn", fn_hz), ("xi", xi)):
        if arr.size == 0:
            raise ValueError(f"{name}: the grid axis is empty")
    if (xi <= 0).any() or not np.isfinite(xi).all():
        raise ValueError(f"xi = {xi[(xi <= 0) | ~np.isfinite(xi)][0]:g}: must be > 0")
    if (fn_hz < 0).any() or not np.isfinite(fn_hz).all():
        raise ValueError(f"fn = {fn_hz[(fn_hz < 0) | ~np.isfinite(fn_hz)][0]:g}: must be ≥ 0")
    F, X = np.meshgrid(fn_hz, xi, indexing="ij")
    k_s, b_s = stiffness_damping(scenario.vehicle.sprung_mass, F, X)
    validate_design(k_s, b_s)
    n_total = speeds.size * road_ks.size * seeds.size * F.size
    check_grid_size(n_total, seeds.size)
    cells = []
    for v in speeds:
        for k in road_ks:
            cell = scenario._replace(speed=float(v), road=scenario.road._replace(
                k=float(k), iso_class=None))
            validate_scenario(cell, k_s.ravel())
            cells.append(cell)
    shape = (speeds.size, road_ks.size, seeds.size, fn_hz.size, xi.size)
    values = {m: np.empty(shape, np.float64) for m in METRICS}
    status = np.empty(shape, np.int32)
    for idx, cell in enumerate(cells):
        i, j = divmod(idx, road_ks.size)
        m = simulate(cell, k_s.ravel(), b_s.ravel(), seeds, method=method, dtype=dtype,
                     max_batch=max_batch, on_chunk=on_chunk, validate=False,
                     devices=devices)
        st = np.asarray(m.status).reshape(shape[2:])
        status[i, j] = st
        for name in METRICS:
            arr = np.asarray(getattr(m, name), np.float64).reshape(shape[2:])
            values[name][i, j] = np.where(st == STATUS_OK, arr, np.nan)
    coords = {"speed": speeds, "road_k": road_ks, "seed": seeds, "f_ns": fn_hz, "xi": xi}
    return SweepResult(DIMS, coords, values, status, k_s, b_s, scenario.vehicle.static_load)


def summarize(values: np.ndarray, axis: int = 2) -> dict:
    """Monte Carlo statistics over the seed axis, ignoring failed (NaN) simulations.

    Returns ``{stat: array}`` for :data:`STATISTICS` (std with ddof = 0, percentiles by linear
    interpolation, as numpy's defaults); all-NaN points give NaN.
    """
    values = np.asarray(values)
    if not np.isnan(values).any():  # numpy's nan-aware percentile is ~100× slower
        p05, p50, p95 = np.percentile(values, [5, 50, 95], axis=axis)
        return {"mean": values.mean(axis=axis), "std": values.std(axis=axis),
                "p05": p05, "p50": p50, "p95": p95}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN points: NaN is the answer
        p05, p50, p95 = np.nanpercentile(values, [5, 50, 95], axis=axis)
        return {"mean": np.nanmean(values, axis=axis), "std": np.nanstd(values, axis=axis),
                "p05": p05, "p50": p50, "p95": p95}


def summary_columns(result: SweepResult) -> dict:
    """``sweep.csv`` columns: one row per (speed, K, f_ns, ξ) with statistics over the seeds."""
    n_speed, n_k, n_seed, n_fn, n_xi = result.shape
    grid = np.meshgrid(result.coords["speed"], result.coords["road_k"], result.coords["f_ns"],
                       result.coords["xi"], indexing="ij")
    cols = {
        "f_ns": grid[2].ravel(),
        "xi": grid[3].ravel(),
        "k_s": np.broadcast_to(result.k_s, (n_speed, n_k, n_fn, n_xi)).ravel(),
        "b_s": np.broadcast_to(result.b_s, (n_speed, n_k, n_fn, n_xi)).ravel(),
        "speed": grid[0].ravel(),
        "road_k": grid[1].ravel(),
        "seeds": np.full(grid[0].size, n_seed),
        "n_failed": result.n_failed().ravel(),
    }
    for metric in ("acc_rms", "fdyn_rms", "travel_rms"):
        stats = summarize(result.values[metric])
        for stat in STATISTICS:
            cols[f"{metric}_{stat}"] = stats[stat].ravel()
    acc = cols["acc_rms_mean"]
    fdyn = cols["fdyn_rms_mean"]
    cols["safety_margin_mean"] = criteria.safety_margin(fdyn, result.static_force)
    cols["comfort_mean"] = criteria.comfort_label(acc)
    cols["safe_mean"] = criteria.is_safe(fdyn, result.static_force)
    return cols


def to_npz_arrays(result: SweepResult) -> dict:
    """Plain arrays for ``sweep.npz``: per-seed values, status and named coordinates."""
    arrays = {f"coord_{d}": np.asarray(result.coords[d]) for d in result.dims}
    arrays["dims"] = np.asarray(result.dims)
    arrays["status"] = result.status
    arrays["k_s"] = result.k_s
    arrays["b_s"] = result.b_s
    arrays["static_force"] = np.asarray(result.static_force)
    for m in METRICS:
        arrays[m] = result.values[m]
    return arrays


def from_npz_arrays(arrays: dict) -> SweepResult:
    """Inverse of :func:`to_npz_arrays`."""
    dims = tuple(str(d) for d in arrays["dims"])
    coords = {d: arrays[f"coord_{d}"] for d in dims}
    values = {m: arrays[m] for m in METRICS}
    return SweepResult(dims, coords, values, arrays["status"], arrays["k_s"], arrays["b_s"],
                       float(arrays["static_force"]))
