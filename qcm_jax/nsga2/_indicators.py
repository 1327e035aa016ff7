"""Quality indicators of a Pareto-front approximation: exact hypervolume and spread.

`hypervolume_2d` runs under jit (NSGA-II's per-generation indicator); `hypervolume` is exact
for any number of objectives, in numpy, for use outside jit (e.g. three objectives).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import InputError
from ._order import lexsort

__all__ = ["hypervolume", "hypervolume_2d", "spread"]


def hypervolume_2d(
    f: jax.Array, ref_point: jax.Array, mask: jax.Array | None = None, *, presorted: bool = False
) -> jax.Array:
    """Exact area dominated by a set of 2-objective points and bounded by `ref_point`.

    Sort by f1, take the running minimum of f2 (the staircase) and add the rectangles; points
    that do not strictly dominate the reference point, masked-out rows and rows with a NaN add
    nothing. O(N log N), jittable.

    Args:
        f: (N, 2) objective values (minimized).
        ref_point: (2,) reference point.
        mask: optional (N,) bool, the rows to include.
        presorted: f is already sorted by f1 (ties in any order), skip the sort.

    Returns:
        () hypervolume, in the product of the objectives' units.
    """
    f = jnp.asarray(f)
    ref_point = jnp.asarray(ref_point, f.dtype)
    keep = jnp.all(f < ref_point, axis=1)  # False for NaN rows
    if mask is not None:
        keep = keep & mask
    # Excluded rows become the reference point: zero width, and they never lower the staircase,
    # wherever they sit in the order.
    f = jnp.where(keep[:, None], f, ref_point)
    if not presorted:
        f = f[lexsort((f[:, 1], f[:, 0]))]
    f1, f2 = f[:, 0], f[:, 1]
    staircase = jax.lax.cummin(f2)
    previous = jnp.concatenate([ref_point[1:], staircase[:-1]])
    return jnp.sum((ref_point[0] - f1) * (previous - staircase))


def spread(f: jax.Array, mask: jax.Array, *, presorted: bool = False) -> jax.Array:
    """Deb's spread Delta without the extreme-point terms (the true front is not known).

    Delta = sum_i |d_i - mean(d)| / (n_gaps * mean(d)): 0 for evenly spaced points, larger for
    clustered ones. With 2 objectives d_i are the gaps between neighbours sorted by f1
    (Deb et al. 2002, eq. 1 with d_f = d_l = 0); with more, each point's distance to its
    nearest neighbour. 0 when fewer than 3 points (or all gaps 0).

    Args:
        f: (N, M) objective values.
        mask: (N,) bool, the points of the front.
        presorted: (2 objectives) f is already sorted by (f1, f2), skip the sort.

    Returns:
        () spread, dimensionless.
    """
    n, n_obj = f.shape
    f = jnp.where(mask[:, None] & jnp.isfinite(f), f, jnp.inf)
    mask = mask & jnp.all(jnp.isfinite(f), axis=1)
    count = jnp.sum(mask)
    if n_obj == 2:
        order = jnp.arange(n) if presorted else lexsort((f[:, 1], f[:, 0]))
        fs = f[order]
        in_front = mask[order]
        # Consecutive front members, skipping the rows in between that are not on the front.
        previous = jax.lax.cummax(jnp.where(in_front, jnp.arange(n), -1))
        previous = jnp.concatenate([jnp.full(1, -1), previous[:-1]])
        gap_valid = in_front & (previous >= 0)
        diff = jnp.where(gap_valid[:, None], fs - fs[jnp.maximum(previous, 0)], 0.0)
        gaps = jnp.sqrt(jnp.sum(diff**2, axis=1))
        n_gaps = count - 1
    else:
        diff = jnp.where(mask[:, None, None] & mask[None, :, None], f[:, None] - f[None, :], 0.0)
        dist = jnp.sqrt(jnp.sum(diff**2, axis=-1))
        dist = jnp.where(mask[:, None] & mask[None, :] & ~jnp.eye(n, dtype=bool), dist, jnp.inf)
        gap_valid = mask
        gaps = jnp.where(mask, jnp.min(dist, axis=1), 0.0)
        n_gaps = count
    n_gaps_safe = jnp.maximum(n_gaps, 1)
    mean_gap = jnp.sum(jnp.where(gap_valid, gaps, 0.0)) / n_gaps_safe
    deviation = jnp.sum(jnp.where(gap_valid, jnp.abs(gaps - mean_gap), 0.0))
    ok = (count >= 3) & (mean_gap > 0)
    return jnp.where(ok, deviation / jnp.where(ok, n_gaps_safe * mean_gap, 1.0), 0.0)


def _area_2d(f: np.ndarray, ref: np.ndarray) -> float:
    """Area dominated by (n, 2) points that all lie strictly below `ref` (2,)."""
    f = f[np.lexsort((f[:, 1], f[:, 0]))]
    staircase = np.minimum.accumulate(f[:, 1])
    previous = np.concatenate([ref[1:], staircase[:-1]])
    return float(np.sum((ref[0] - f[:, 0]) * (previous - staircase)))


def _volume_3d(f: np.ndarray, ref: np.ndarray) -> float:
    """Volume dominated by (n, 3) points that all lie strictly below `ref` (3,), in O(n^2).

    HSO's slices along f3 (below) computed at once: with the points ranked by f1 (columns) and
    by f3 (rows), Y[k, i] holds f2 of the point of f3-rank k and f1-rank i (+inf elsewhere). Its
    running minimum down the rows and then along the columns, M[k, i], is the staircase height
    of the slice that holds the k + 1 lowest points in f3, over the f1 interval after the
    i-th f1 value; the slice's area is sum_i width_i (ref2 - M[k, i]), its thickness the gap
    to the next f3. One (n, n) array: ~0.1 ms for 100 points, ~20 ms for 1,000.
    """
    n = len(f)
    by_f1 = np.argsort(f[:, 0], kind="stable")
    by_f3 = np.argsort(f[:, 2], kind="stable")
    rank_f1 = np.empty(n, np.intp)
    rank_f1[by_f1] = np.arange(n)
    staircase = np.full((n, n), np.inf)
    staircase[np.arange(n), rank_f1[by_f3]] = f[by_f3, 1]
    np.minimum.accumulate(staircase, axis=0, out=staircase)
    np.minimum.accumulate(staircase, axis=1, out=staircase)
    widths = np.diff(np.append(f[by_f1, 0], ref[0]))
    heights = np.diff(np.append(f[by_f3, 2], ref[2]))
    areas = (ref[1] - np.minimum(staircase, ref[1])) @ widths  # +inf (no point yet): 0
    return float(areas @ heights)


def _slices(f: np.ndarray, ref: np.ndarray) -> float:
    """Hypervolume by slicing the last objective (HSO, While et al. 2006): between consecutive
    values of f_m, the points at or below the slice span a constant (m-1)-D volume."""
    if f.shape[1] == 2:
        return _area_2d(f, ref)
    if f.shape[1] == 3:
        return _volume_3d(f, ref)
    f = f[np.argsort(f[:, -1], kind="stable")]
    heights = np.diff(np.append(f[:, -1], ref[-1]))
    volume = 0.0
    for k in np.flatnonzero(heights > 0):
        volume += _slices(f[: k + 1, :-1], ref[:-1]) * heights[k]
    return volume


def hypervolume(f, ref_point) -> float:
    """Exact hypervolume (Lebesgue measure) dominated by `f` and bounded by `ref_point`.

    Any number of objectives >= 2, minimized; numpy in float64, not jittable. Points that do
    not strictly dominate the reference point, and rows with a NaN, add nothing. Two
    objectives: O(n log n); three: O(n^2 log n) by slicing f3 (0.25 s for 1,000 points);
    m objectives: O(n^(m-1) log n), meant for m <= 4 and a few hundred points.

    Args:
        f: (n, m) objective values (a final front, e.g. `Result.f`).
        ref_point: (m,) reference point, in the objectives' units.

    Returns:
        The hypervolume, in the product of the objectives' units.

    Raises:
        InputError: f not (n, m) with m >= 2, or ref_point not m finite numbers.
    """
    f = np.asarray(f, np.float64)
    if f.ndim != 2 or f.shape[1] < 2:
        raise InputError(f"f must be an (n, m) array with m >= 2 objectives, got shape {f.shape}")
    ref = np.asarray(ref_point, np.float64)
    if ref.shape != (f.shape[1],) or not np.all(np.isfinite(ref)):
        raise InputError(
            f"ref_point must be {f.shape[1]} finite numbers (one per objective), got {ref_point!r}"
        )
    f = f[np.all(f < ref, axis=1)]  # NaN compares False
    if len(f) == 0:
        return 0.0
    return _slices(f, ref)
