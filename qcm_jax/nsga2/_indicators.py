"""Quality indicators of a Pareto-front approximation: exact hypervolume and spread.

`hypervolume_2d` runs under jit (NSGA-II's per-generation indicator); `hypervolume` is exact
for any number of objectives, in numpy, for use outside jit (e.g. three objectives).
"""

from __future__ import annotations

import bisect

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import InputError
from ._columns import all_columns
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
    f = _staircase_points(f, ref_point, mask)
    if not presorted:
        f = f[lexsort((f[:, 1], f[:, 0]))]
    return _staircase_area(f, ref_point, jax.lax.cummin(f[:, 1]))


def _staircase_points(f, ref_point, mask):
    """The points of `hypervolume_2d`: the excluded ones (masked out, not strictly below the
    reference point, NaN) moved onto it: zero width, and they never lower the staircase,
    wherever they sit in the order."""
    keep = all_columns(f < ref_point)  # False for NaN rows
    if mask is not None:
        keep = keep & mask
    return jnp.where(keep[:, None], f, ref_point)


def _staircase_area(f, ref_point, staircase):
    """Area under the staircase (N,) = running minimum of f2 of points sorted by f1."""
    previous = jnp.concatenate([ref_point[1:], staircase[:-1]])
    return jnp.sum((ref_point[0] - f[:, 0]) * (previous - staircase))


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
    f, mask = _front_points(f, mask)
    if n_obj == 2:
        if not presorted:
            order = lexsort((f[:, 1], f[:, 0]))
            f, mask = f[order], mask[order]
        last_member = jax.lax.cummax(jnp.where(mask, jnp.arange(n), -1))
        return _spread_of_neighbours(f, mask, last_member)
    # Squared distances objective by objective, (N, N) arrays column against column (an
    # (N, N, M) difference reduced over M is ~20x slower on XLA:CPU), and the square root
    # of the nearest one only (sqrt is monotone, so it commutes with the minimum).
    f_valid = jnp.where(mask[:, None], f, 0.0)
    squared = sum((f_valid[:, m, None] - f_valid[None, :, m]) ** 2 for m in range(n_obj))
    pair = mask[:, None] & mask[None, :] & ~jnp.eye(n, dtype=bool)
    nearest = jnp.min(jnp.where(pair, squared, jnp.inf), axis=1)
    gaps = jnp.where(mask, jnp.sqrt(nearest), 0.0)
    return _spread_of_gaps(gaps, mask, jnp.sum(mask))


def _front_points(f, mask):
    """The front's rows of `spread`: rows off it or with a non-finite entry at +inf, out."""
    f = jnp.where(mask[:, None] & jnp.isfinite(f), f, jnp.inf)
    return f, mask & all_columns(jnp.isfinite(f))


def _spread_of_neighbours(f, in_front, last_member):
    """`spread` of 2-objective points sorted by (f1, f2); last_member (N,): the position of
    the last front member at or before each position, -1 if none."""
    # Consecutive front members, skipping the rows in between that are not on the front.
    previous = jnp.concatenate([jnp.full(1, -1, last_member.dtype), last_member[:-1]])
    gap_valid = in_front & (previous >= 0)
    diff = jnp.where(gap_valid[:, None], f - f[jnp.maximum(previous, 0)], 0.0)
    # Two squares >= +0: their sum is the same in any order (jnp.sum's, too).
    gaps = jnp.sqrt(diff[:, 0] ** 2 + diff[:, 1] ** 2)
    return _spread_of_gaps(gaps, gap_valid, jnp.sum(in_front) - 1, jnp.sum(in_front))


def _spread_of_gaps(gaps, gap_valid, n_gaps, count=None):
    """Delta of the valid gaps: sum |d_i - mean| / (n_gaps * mean); 0 below 3 points."""
    count = n_gaps if count is None else count
    n_gaps_safe = jnp.maximum(n_gaps, 1)
    mean_gap = jnp.sum(jnp.where(gap_valid, gaps, 0.0)) / n_gaps_safe
    deviation = jnp.sum(jnp.where(gap_valid, jnp.abs(gaps - mean_gap), 0.0))
    ok = (count >= 3) & (mean_gap > 0)
    return jnp.where(ok, deviation / jnp.where(ok, n_gaps_safe * mean_gap, 1.0), 0.0)


def indicators_of_sorted_pairs(f, ref_point, hypervolume_mask, front_mask):
    """(hypervolume_2d, spread) of 2-objective points sorted by (f1, f2), sharing one running
    minimum: the staircase, and (negated) the last front member before each position
    (exact: positions below 2**24 as floats)."""
    n = f.shape[0]
    ref_point = jnp.asarray(ref_point, f.dtype)
    hv_points = _staircase_points(f, ref_point, hypervolume_mask)
    front, in_front = _front_points(f, front_mask)
    member = jnp.where(in_front, jnp.arange(n), -1).astype(f.dtype)
    running = jax.lax.cummin(jnp.stack([hv_points[:, 1], -member]), axis=1)
    last_member = (-running[1]).astype(jnp.int32)
    return (_staircase_area(hv_points, ref_point, running[0]),
            _spread_of_neighbours(front, in_front, last_member))


def _area_2d(f: np.ndarray, ref: np.ndarray) -> float:
    """Area dominated by (n, 2) points that all lie strictly below `ref` (2,)."""
    f = f[np.lexsort((f[:, 1], f[:, 0]))]
    staircase = np.minimum.accumulate(f[:, 1])
    previous = np.concatenate([ref[1:], staircase[:-1]])
    return float(np.sum((ref[0] - f[:, 0]) * (previous - staircase)))


def _volume_3d(f: np.ndarray, ref: np.ndarray) -> float:
    """Volume dominated by (n, 3) points that all lie strictly below `ref` (3,), O(n log n)
    comparisons (Beume et al. 2009's sweep, with a sorted list in place of the tree).

    The points are swept in increasing f3; the 2-D front of those seen so far, projected on
    (f1, f2), is kept as a staircase (f1 increasing, f2 decreasing) with its area up to ref.
    A point the staircase dominates adds nothing; otherwise it removes the steps it dominates
    and adds the area between its corner and the old staircase. The slab up to the next f3
    adds area times thickness. ~3 ms for 1,000 points (the (n, n) table of HSO's slices that
    this replaced took ~20 ms).
    """
    f = f[np.argsort(f[:, 2], kind="stable")]
    thickness = np.diff(np.append(f[:, 2], ref[2])).tolist()
    # Sentinels: a step at f1 = -inf of height ref2 (nothing dominated yet), and one at
    # f1 = ref1 of height -inf (the end; no point removes it).
    xs = [-np.inf, float(ref[0])]
    ys = [float(ref[1]), -np.inf]
    area = volume = 0.0
    for (x, y, _), dz in zip(f.tolist(), thickness):
        k = bisect.bisect_right(xs, x)  # xs[k - 1] <= x < xs[k]
        if ys[k - 1] <= y:  # weakly dominated by the step at or before x
            volume += area * dz
            continue
        first = k - 1 if xs[k - 1] == x else k  # a step at the same f1, higher: dominated
        height, left, j = ys[k - 1], x, k
        while ys[j] >= y:  # the steps after x that the point dominates
            area += (xs[j] - left) * (height - y)
            height, left, j = ys[j], xs[j], j + 1
        area += (xs[j] - left) * (height - y)
        xs[first:j] = [x]
        ys[first:j] = [y]
        volume += area * dz
    return volume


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
    objectives: O(n log n); three: a sweep along f3, O(n log n) comparisons (~3 ms for
    1,000 points);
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
