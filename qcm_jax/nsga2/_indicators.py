"""Quality indicators of a Pareto-front approximation: exact 2-D hypervolume and spread."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ._order import lexsort

__all__ = ["hypervolume_2d", "spread"]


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
