"""Crowding distance (Deb et al. 2002, sec. III-B), for all fronts at once."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

__all__ = ["crowding_distance"]


def crowding_distance(f: jax.Array, rank: jax.Array) -> jax.Array:
    """Crowding distance of every row within its own front.

    For each objective m, the members of a front are sorted by f_m (ties kept in row order);
    the first and last get +inf, every other one adds (f_m[next] - f_m[prev]) / (max - min of
    f_m over the front), or 0 when that span is 0. Not divided by M, as in the paper.

    Args:
        f: (N, M) objective values; non-finite entries are read as 0, so give their rows a
            front of their own (as `constrained_rank` does) to keep them from the others.
        rank: (N,) int front index of each row.

    Returns:
        (N,) crowding distances, >= 0 or +inf; larger means less crowded.
    """
    n, n_obj = f.shape
    f = jnp.where(jnp.isfinite(f), f, 0.0)
    distance = jnp.zeros(n, f.dtype)
    positions = jnp.arange(n)
    for m in range(n_obj):
        values = f[:, m]
        order = jnp.lexsort((values, rank))
        v_sorted, r_sorted = values[order], rank[order]
        front_changes = r_sorted[1:] != r_sorted[:-1]
        is_first = jnp.concatenate([jnp.ones(1, bool), front_changes])
        is_last = jnp.concatenate([front_changes, jnp.ones(1, bool)])
        # Sorted by (front, value): a front's extremes sit at its first and last positions.
        first_position = lax.cummax(jnp.where(is_first, positions, 0))
        last_position = lax.cummin(jnp.where(is_last, positions, n - 1), reverse=True)
        span = v_sorted[last_position] - v_sorted[first_position]
        gap = jnp.roll(v_sorted, -1) - jnp.roll(v_sorted, 1)
        interior = jnp.where(span > 0, gap / jnp.where(span > 0, span, 1.0), 0.0)
        contribution = jnp.where(is_first | is_last, jnp.inf, interior)
        distance = distance.at[order].add(contribution)
    return distance
