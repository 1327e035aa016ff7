"""Crowding distance (Deb et al. 2002, sec. III-B), for all fronts at once."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

from ._order import lexsort

__all__ = ["crowding_distance"]


def crowding_distance(f: jax.Array, rank: jax.Array, *, max_rank: int | None = None) -> jax.Array:
    """Crowding distance of every row within its own front.

    As pymoo's `calc_crowding_distance`: for each objective m, the members of a front are
    sorted by f_m (ties kept in row order); the first and last get +inf, every other one
    (f_m[next] - f_m[prev]) / (max - min of f_m over the front); an objective whose span over
    the front is 0 adds 0 to every member, extremes included. The sum is divided by M (as
    pymoo; the paper does not), and every member of a front of 1 or 2 rows gets +inf.

    Args:
        f: (N, M) objective values; non-finite entries are read as 0, so give their rows a
            front of their own (as `constrained_rank` does) to keep them from the others.
        rank: (N,) int front index of each row.
        max_rank: optional static bound: every rank lies in [0, max_rank] (NSGA-II's lie in
            [0, N]), so the sort takes max_rank.bit_length() bits of it, not 32.

    Returns:
        (N,) crowding distances, >= 0 or +inf; larger means less crowded.
    """
    n, n_obj = f.shape
    f = jnp.where(jnp.isfinite(f), f, 0.0)
    values = f.T  # (M, N): one row per objective, all sorted by one call
    ranks = jnp.broadcast_to(rank, values.shape)
    rank_bits = None if max_rank is None else max(1, int(max_rank).bit_length())
    order = lexsort((values, ranks), axis=1, bits=(None, rank_bits))
    v_sorted = jnp.take_along_axis(values, order, axis=1)
    r_sorted = jnp.asarray(rank)[order]
    positions = jnp.broadcast_to(jnp.arange(n), values.shape)
    front_changes = r_sorted[:, 1:] != r_sorted[:, :-1]
    edge = jnp.ones((n_obj, 1), bool)
    is_first = jnp.concatenate([edge, front_changes], axis=1)
    is_last = jnp.concatenate([front_changes, edge], axis=1)
    # Sorted by (front, value): a front's extremes sit at its first and last positions. Both
    # from one running maximum (each is a few kernels on XLA:CPU): the last position is the
    # running maximum of the reversed rows, counted from the end.
    marks = jnp.concatenate([
        jnp.where(is_first, positions, 0),
        jnp.where(is_last, n - 1 - positions, 0)[:, ::-1],
    ])
    running = lax.cummax(marks, axis=1)
    first_position = running[:n_obj]
    last_position = n - 1 - running[n_obj:, ::-1]
    ends = jnp.take_along_axis(v_sorted, jnp.concatenate([last_position, first_position], axis=1),
                               axis=1)
    span = ends[:, :n] - ends[:, n:]
    # Neighbours' difference; the ends of each row are a front's extremes, overwritten below.
    if n >= 3:
        gap = jnp.pad(v_sorted[:, 2:] - v_sorted[:, :-2], ((0, 0), (1, 1)))
    else:  # every row is an extreme
        gap = jnp.zeros_like(v_sorted)
    interior = gap / jnp.where(span > 0, span, 1.0)
    contribution = jnp.where(span > 0, jnp.where(is_first | is_last, jnp.inf, interior), 0.0)
    small_front = (last_position - first_position) < 2
    contribution = jnp.where(small_front, jnp.inf, contribution)
    # Back to row order (one scatter for all objectives), then summed objective by objective,
    # as the sum is defined.
    objective = jnp.broadcast_to(jnp.arange(n_obj)[:, None], values.shape)
    unsorted = jnp.zeros(values.shape, f.dtype).at[objective, order].add(contribution)
    distance = unsorted[0]
    for m in range(1, n_obj):
        distance = distance + unsorted[m]
    return distance / n_obj
