"""Grids of designs over many roads: labelled per-seed results and Monte Carlo statistics.

A sweep is the full grid speed × road K × road seed × f_ns × ξ_s. Each (speed, K) cell is one
batched call of :func:`qcm_jax.simulate.simulate` (designs × seeds at once, chunked to bound
memory); the result keeps every per-seed value with named axes, so statistics can be taken
over the seeds and checked against them.

A long sweep survives a kill: with ``checkpoint=FOLDER`` the grid runs block by block (a range
of designs × a range of seeds of one cell) and each finished block is saved on its own,
checksummed (:func:`qcm_jax.checkpoints.save_checkpoint`); ``resume=True`` loads the blocks
found there and computes only the others. A simulation's result does not depend on the batch it
is in, so the resumed result is bit-identical to an uninterrupted run's.
"""

from __future__ import annotations

import hashlib
import os
import warnings
from pathlib import Path
from typing import NamedTuple

import numpy as np

from qcm_jax import criteria, limits
from qcm_jax.checkpoints import CheckpointError, load_checkpoint, save_checkpoint
from qcm_jax.metadata import git_state, project_version
from qcm_jax.simulate import STATUS_OK, Scenario, n_steps, simulate, validate_scenario
from qcm_jax.types import METRIC_NAMES
from qcm_jax.vehicle import stiffness_damping, validate_design

__all__ = [
    "CHECKPOINT_DIR",
    "METRICS",
    "STATISTICS",
    "SweepResult",
    "check_grid_size",
    "check_sizes",
    "from_npz_arrays",
    "plan_blocks",
    "read_checkpoint_header",
    "remove_checkpoint",
    "run_sweep",
    "summarize",
    "summary_columns",
    "to_npz_arrays",
]

DIMS = ("speed", "road_k", "seed", "f_ns", "xi")
METRICS = METRIC_NAMES
STATISTICS = ("mean", "std", "p05", "p50", "p95")
CHECKPOINT_DIR = "checkpoint"  # inside a sweep's output folder, removed when it is finished
_HEADER = "sweep.npz"  # the run's identity; the blocks are block_NNNNNN.npz beside it
_KIND = "qcm_jax sweep checkpoint v1"
STEPS_PER_BLOCK = 2**34  # simulation steps between two checkpoints (~5 s of 2 CPU cores)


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


def check_sizes(scenario: Scenario, n_fn: int, n_xi: int, n_seeds: int, speeds,
                n_road_k: int, method: str = "time") -> None:
    """Refuse, before anything is allocated, a sweep whose roads or results cannot be held
    (:mod:`qcm_jax.limits`): every speed's road (a block's roads at a time), the whole
    grid's per-seed results."""
    settle = scenario.settle_time if scenario.transient == "discard" else 0.0
    for v in speeds:
        limits.check_road(scenario.road, float(v), scenario.dt, settle_time=settle,
                          n_roads=min(int(n_seeds), limits.ROADS_AT_ONCE), method=method)
    check_grid_size(len(speeds) * n_road_k * n_seeds * n_fn * n_xi, n_seeds)


def check_grid_size(n_simulations: int, n_seeds: int) -> None:
    """Refuse a grid whose per-seed results could not be held in memory, saying how to split
    (:func:`qcm_jax.limits.check_sweep`)."""
    limits.check_sweep(n_simulations, n_simulations // max(int(n_seeds), 1))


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
    checkpoint=None,
    resume: bool = False,
    block_size: int | None = None,
    info=None,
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
        checkpoint: a folder to save each finished block in (created; see the module's
            docstring), or None.
        resume: load the blocks already in ``checkpoint`` instead of computing them; the
            checkpoint must be of these very inputs, by this qcm_jax version.
        block_size: simulations per block (default: about :data:`STEPS_PER_BLOCK` time steps'
            worth). The result does not depend on it.
        info: JSON-able dict kept in the checkpoint's header (the CLI keeps its settings there).

    Returns:
        :class:`SweepResult`.

    Raises:
        ValueError: bad inputs, or (``resume``) a checkpoint of other inputs, of another
            version, or missing, truncated or corrupt
            (:class:`qcm_jax.checkpoints.CheckpointError`).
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
    check_sizes(scenario, fn_hz.size, xi.size, seeds.size, speeds, road_ks.size, method)
    F, X = np.meshgrid(fn_hz, xi, indexing="ij")
    k_s, b_s = stiffness_damping(scenario.vehicle.sprung_mass, F, X)
    validate_design(k_s, b_s)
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
    # (cell, seed, design) views of the same memory, filled block by block
    flat = {m: v.reshape(len(cells), seeds.size, F.size) for m, v in values.items()}
    flat_status = status.reshape(len(cells), seeds.size, F.size)
    if block_size is None:
        block_size = max(1, STEPS_PER_BLOCK // max(n_steps(c) for c in cells))
    blocks = plan_blocks(len(cells), F.size, seeds.size, block_size)
    saved = None
    if checkpoint is not None:
        inputs = {"scenario": scenario, "fn": fn_hz, "xi": xi, "seeds": seeds, "speeds": speeds,
                  "road_ks": road_ks, "method": method, "dtype": np.dtype(dtype).name,
                  "blocks": blocks}
        saved = _Checkpoint(Path(checkpoint), _fingerprint(inputs), len(blocks))
        if resume:
            saved.check_header()
        else:
            saved.start(block_size, info)
    k_flat, b_flat = k_s.ravel(), b_s.ravel()
    for number, (c, d0, d1, s0, s1) in enumerate(blocks):
        arrays = None if saved is None or not resume else saved.load_block(
            number, (s1 - s0, d1 - d0))
        if arrays is None:
            m = simulate(cells[c], k_flat[d0:d1], b_flat[d0:d1], seeds[s0:s1], method=method,
                         dtype=dtype, max_batch=max_batch, on_chunk=on_chunk, validate=False,
                         devices=devices)
            st = np.asarray(m.status, np.int32)
            arrays = {"status": st}
            for name in METRICS:
                arr = np.asarray(getattr(m, name), np.float64)
                arrays[name] = np.where(st == STATUS_OK, arr, np.nan)
            if saved is not None:
                saved.save_block(number, arrays)
        elif on_chunk is not None:
            on_chunk((d1 - d0) * (s1 - s0))  # done before the kill: counts as done
        flat_status[c, s0:s1, d0:d1] = arrays["status"]
        for name in METRICS:
            flat[name][c, s0:s1, d0:d1] = arrays[name]
    coords = {"speed": speeds, "road_k": road_ks, "seed": seeds, "f_ns": fn_hz, "xi": xi}
    return SweepResult(DIMS, coords, values, status, k_s, b_s, scenario.vehicle.static_load)


def plan_blocks(n_cells: int, n_designs: int, n_seeds: int, block_size: int) -> list:
    """The blocks a sweep runs (and checkpoints) one at a time, in order.

    Returns:
        ``[(cell, design_start, design_stop, seed_start, seed_stop), ...]``: each block holds at
        most ``block_size`` simulations (at least one), a range of seeds of a range of designs
        of one (speed, K) cell.
    """
    if int(block_size) != block_size or block_size < 1:
        raise ValueError(f"block_size = {block_size!r}: must be a whole number ≥ 1")
    seeds_per = min(n_seeds, int(block_size))
    designs_per = max(1, int(block_size) // seeds_per)
    return [(c, d, min(d + designs_per, n_designs), s, min(s + seeds_per, n_seeds))
            for c in range(n_cells) for d in range(0, n_designs, designs_per)
            for s in range(0, n_seeds, seeds_per)]


def _fingerprint(inputs: dict) -> str:
    """SHA-256 of everything a sweep's numbers depend on (floats exactly, arrays by bytes)."""
    digest = hashlib.sha256(_KIND.encode())
    for name in sorted(inputs):
        value = inputs[name]
        digest.update(name.encode() + b"\0")
        if isinstance(value, np.ndarray):
            digest.update(f"{value.dtype.str}{value.shape}".encode() + value.tobytes())
        else:
            digest.update(repr(value).encode())  # NamedTuples of floats: exact reprs
        digest.update(b"\0")
    return digest.hexdigest()


def _version() -> dict:
    # The version and the commit: another build may round differently in the last bits.
    return {"qcm_jax_version": project_version(), "git_commit": git_state()["commit"]}


def read_checkpoint_header(folder) -> dict:
    """The header of the sweep checkpoint in ``folder`` (its ``info`` holds what the run was
    given), checked to be a sweep checkpoint written by this qcm_jax version.

    Raises:
        qcm_jax.checkpoints.CheckpointError: no checkpoint, a corrupt one, or one of another
            version.
    """
    path = Path(folder) / _HEADER
    _arrays, meta = load_checkpoint(path)
    if meta.get("kind") != _KIND:
        raise CheckpointError(f"{path}: not a sweep checkpoint")
    made, this = {k: meta.get(k) for k in _version()}, _version()
    if made != this:
        def text(v):
            return f"{v['qcm_jax_version']} (commit {(v['git_commit'] or 'unknown')[:12]})"
        raise CheckpointError(f"{path}: made by qcm-jax {text(made)}, this is {text(this)}; "
                              "its blocks may differ in the last bits: start a new sweep")
    return meta


def remove_checkpoint(folder) -> None:
    """Delete a sweep checkpoint (its header and blocks, then the folder if it is empty)."""
    folder = Path(folder)
    if not folder.is_dir():
        return
    for path in folder.iterdir():
        if path.name == _HEADER or (path.name.startswith("block_")
                                    and path.suffix == ".npz"):
            path.unlink(missing_ok=True)
    _remove_temporaries(folder)
    try:
        folder.rmdir()
    except OSError:
        pass  # someone else's file in it: leave the folder


def _remove_temporaries(folder: Path) -> None:
    # atomic_write's temporary files (".NAME.XXXX.SUFFIX.tmp") left by a kill mid-write
    for path in folder.glob(".*.tmp"):
        path.unlink(missing_ok=True)


class _Checkpoint:
    """A sweep's checkpoint folder: the header (identity of the run) and one file per block."""

    def __init__(self, folder: Path, fingerprint: str, n_blocks: int):
        self.folder, self.fingerprint, self.n_blocks = folder, fingerprint, n_blocks

    def _block_path(self, number: int) -> Path:
        return self.folder / f"block_{number:06d}.npz"

    def start(self, block_size: int, info) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        remove_checkpoint(self.folder)  # another run's blocks must not be taken for ours
        self.folder.mkdir(parents=True, exist_ok=True)
        save_checkpoint(self.folder / _HEADER, {}, {
            "kind": _KIND, **_version(), "fingerprint": self.fingerprint,
            "n_blocks": self.n_blocks, "block_size": int(block_size),
            "info": {} if info is None else info})

    def check_header(self) -> None:
        meta = read_checkpoint_header(self.folder)
        if meta.get("fingerprint") != self.fingerprint:
            raise CheckpointError(
                f"{self.folder / _HEADER}: the checkpoint is of another sweep (its scenario, "
                "grid, seeds, method, precision or blocks differ)")
        _remove_temporaries(self.folder)

    def save_block(self, number: int, arrays: dict) -> None:
        save_checkpoint(self._block_path(number), arrays,
                        {"fingerprint": self.fingerprint, "block": number})

    def load_block(self, number: int, shape: tuple) -> dict | None:
        """The block's arrays, or None when it was not finished before the kill."""
        path = self._block_path(number)
        if not os.path.exists(path):
            return None
        arrays, meta = load_checkpoint(path)
        names = {"status", *METRICS}
        if (meta.get("fingerprint") != self.fingerprint or meta.get("block") != number
                or set(arrays) != names or any(a.shape != shape for a in arrays.values())):
            raise CheckpointError(f"{path}: not a block of this sweep's checkpoint")
        return arrays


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
