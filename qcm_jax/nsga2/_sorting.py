"""Fast non-dominated sorting (Deb et al. 2002, sec. III-A), without Python loops.

Two paths give the same ranks:

* two objectives: sort by (f1, f2) once, then peel fronts in a `lax.while_loop`; a point is
  on the current front when every remaining point sorted before it has a larger f2. Each peel
  is one cumulative minimum, so the cost is O(N log N + N * n_fronts) and the memory O(N);
* any number of objectives: the N x N dominance matrix, peeled the same way, packed 32 rows
  to a uint32 word (O(N^2 / 32) memory, and each peel reads N^2 / 32 words instead of N^2
  booleans).

Rows that are not `active` (NaN objectives, eliminated duplicates) take no part in the sort
and are placed on one extra front after all others, so they never dominate, never poison a
comparison, and are the last to survive.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

from ._columns import all_columns
from ._order import PairOrder, lexsort, pair_order

__all__ = ["nondominated_rank", "constrained_rank"]


def _peel_two_objectives(
    f: jax.Array, active: jax.Array, n_stop: int, pair: PairOrder | None = None
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Front index of each active row of a (N, 2) set; -1 for rows not ranked (and the
    number of fronts, and whether any active row is left unranked).

    Inactive rows may hold anything (NaN included): they sort somewhere, never take part.
    `pair` is `pair_order(f)` when the caller has it already.
    """
    n = f.shape[0]
    if pair is None:
        pair = pair_order(f)
    order = pair.order
    f_sorted = f[order]
    f2 = f_sorted[:, 1]
    remaining = active[order]
    # Exact duplicates do not dominate each other: compare a point only with the points
    # sorted before its group of duplicates (which are contiguous after the lexsort).
    group_start = pair.group_start
    rank_sorted = jnp.full(n, -1, jnp.int32)
    # Rows remain while fewer than the active ones are ranked: a count once, not a reduction
    # in every test of the loop (and the callers' test for unranked rows).
    n_active = jnp.sum(active, dtype=jnp.int32)

    def cond(carry):
        _, _, front, n_ranked = carry
        return (n_ranked < n_active) & (n_ranked < n_stop)

    def body(carry):
        remaining, rank_sorted, front, n_ranked = carry
        running_min = lax.cummin(jnp.where(remaining, f2, jnp.inf))
        min_before_group = jnp.where(
            group_start > 0, running_min[jnp.maximum(group_start - 1, 0)], jnp.inf
        )
        on_front = remaining & (min_before_group > f2)
        rank_sorted = jnp.where(on_front, front, rank_sorted)
        return (
            remaining & ~on_front,
            rank_sorted,
            front + 1,
            n_ranked + jnp.sum(on_front, dtype=jnp.int32),
        )

    _, rank_sorted, n_fronts, n_ranked = lax.while_loop(
        cond, body, (remaining, rank_sorted, jnp.int32(0), jnp.int32(0))
    )
    return jnp.zeros(n, jnp.int32).at[order].set(rank_sorted), n_fronts, n_ranked < n_active


WORD_BITS = 32


def _pack_rows(flags: jax.Array) -> jax.Array:
    """(N,) bool -> (ceil(N / 32),) uint32: bit b of word w is flags[32 w + b] (padding 0)."""
    n_words = -(-flags.shape[0] // WORD_BITS)
    flags = jnp.pad(flags, (0, n_words * WORD_BITS - flags.shape[0]))
    bits = flags.reshape(n_words, WORD_BITS).astype(jnp.uint32)
    # The bits are disjoint, so their sum is their OR.
    return jnp.sum(bits << jnp.arange(WORD_BITS, dtype=jnp.uint32), axis=1, dtype=jnp.uint32)


def packed_dominance(f: jax.Array, active: jax.Array) -> jax.Array:
    """The dominance matrix of a (N, M) set, 32 dominating rows to a word.

    Args:
        f: (N, M) finite objective values.
        active: (N,) bool; inactive rows neither dominate nor are dominated.

    Returns:
        (ceil(N / 32), N) uint32: bit b of [w, j] is set when row 32 w + b dominates row j
        (no worse in every objective, better in one; both rows active).
    """
    n, n_obj = f.shape
    n_words = -(-n // WORD_BITS)
    pad = n_words * WORD_BITS - n
    # Row 32 w + b of the padded set is [w, b] here; the padding rows are inactive.
    f_rows = jnp.pad(f, ((0, pad), (0, 0))).reshape(n_words, WORD_BITS, n_obj)
    active_rows = jnp.pad(active, (0, pad)).reshape(n_words, WORD_BITS)

    # Bit by bit, one (N/32, N) comparison per objective, column against column: fused
    # elementwise loops that write each word (an (N, N, M) comparison reduced over M, then
    # packed, is ~20x slower on XLA:CPU). Unrolled by 8: fully unrolled runs ~20 % faster at
    # N = 2,000 but takes twice as long to compile (~0.8 s).
    def add_bit(bit, words):
        row_values = lax.dynamic_index_in_dim(f_rows, bit, axis=1, keepdims=False)  # (W, M)
        row_active = lax.dynamic_index_in_dim(active_rows, bit, axis=1, keepdims=False)
        no_worse = row_active[:, None] & active[None, :]
        better = jnp.zeros((n_words, n), bool)
        for m in range(n_obj):
            no_worse = no_worse & (row_values[:, m, None] <= f[None, :, m])
            better = better | (row_values[:, m, None] < f[None, :, m])
        return words | ((no_worse & better).astype(jnp.uint32) << bit.astype(jnp.uint32))

    return lax.fori_loop(0, WORD_BITS, add_bit, jnp.zeros((n_words, n), jnp.uint32), unroll=8)


def _peel_dominance_matrix(
    f: jax.Array, active: jax.Array, n_stop: int
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Front index of each active row of a (N, M) set from the dominance matrix; -1 if unranked
    (and the number of fronts, and whether any active row is left unranked)."""
    n = f.shape[0]
    dominates = packed_dominance(f, active)
    rank = jnp.full(n, -1, jnp.int32)
    n_active = jnp.sum(active, dtype=jnp.int32)  # as in `_peel_two_objectives`

    def cond(carry):
        _, _, front, n_ranked = carry
        return (n_ranked < n_active) & (n_ranked < n_stop)

    def body(carry):
        remaining, rank, front, n_ranked = carry
        # Row j is dominated by a remaining row when any word of its column shares a bit
        # with the packed `remaining`.
        dominated = jnp.any((dominates & _pack_rows(remaining)[:, None]) != 0, axis=0)
        on_front = remaining & ~dominated
        rank = jnp.where(on_front, front, rank)
        return remaining & ~on_front, rank, front + 1, n_ranked + jnp.sum(on_front, dtype=jnp.int32)

    _, rank, n_fronts, n_ranked = lax.while_loop(
        cond, body, (active, rank, jnp.int32(0), jnp.int32(0))
    )
    return rank, n_fronts, n_ranked < n_active


def _peel(f, active, n_stop, method, pair=None):
    """Fronts of the `active` rows of f (the others may hold anything, NaN included)."""
    if method == "auto":
        method = "sort" if f.shape[1] == 2 else "matrix"
    if method == "sort":
        if f.shape[1] != 2:
            raise ValueError(f"method='sort' needs 2 objectives, got f with shape {f.shape}")
        return _peel_two_objectives(f, active, n_stop, pair)
    if method == "matrix":
        f_clean = jnp.where(active[:, None], f, 0.0)
        return _peel_dominance_matrix(f_clean, active, n_stop)
    raise ValueError(f"method must be 'auto', 'sort' or 'matrix', got {method!r}")


def nondominated_rank(
    f: jax.Array,
    *,
    active: jax.Array | None = None,
    n_stop: int | None = None,
    method: str = "auto",
) -> jax.Array:
    """Pareto front index of each row (0 = non-dominated), minimizing every objective.

    Args:
        f: (N, M) objective values. Rows with a NaN or an infinite entry count as worst.
        active: optional (N,) bool; inactive rows are treated like NaN rows.
        n_stop: stop peeling once at least this many rows are ranked (survival needs no more);
            rows left over share the next front index. None ranks everything.
        method: "sort" (2 objectives only, O(N log N) memory O(N)), "matrix" (dominance
            matrix, any M) or "auto" ("sort" when M == 2).

    Returns:
        (N,) int32 front indices; invalid and inactive rows share one front after all others.
    """
    f = jnp.asarray(f)
    n = f.shape[0]
    valid = all_columns(jnp.isfinite(f))
    if active is not None:
        valid = valid & active
    rank, n_fronts, any_unranked = _peel(f, valid, n if n_stop is None else n_stop, method)
    last = n_fronts + any_unranked
    rank = jnp.where(valid & (rank < 0), n_fronts, rank)
    return jnp.where(valid, rank, last).astype(jnp.int32)


def constrained_rank(
    f: jax.Array,
    violation: jax.Array | None,
    excluded: jax.Array,
    *,
    n_stop: int | None = None,
    method: str = "auto",
    pair: PairOrder | None = None,
) -> jax.Array:
    """Front index under Deb's constrained domination (Deb et al. 2002, sec. IV-A).

    Feasible rows (violation <= 0) are ranked by Pareto dominance first; infeasible rows follow,
    one front per distinct violation value, lower violation first (an infeasible row dominates
    another exactly when its violation is lower). Excluded rows (duplicates) and rows with a
    NaN objective or violation share one last front.

    Args:
        f: (N, M) objective values.
        violation: (N,) sum of positive constraint values, 0 when feasible; None when the
            problem has no constraints (skips the violation sort).
        excluded: (N,) bool, rows to place last regardless of their values.
        n_stop: as in `nondominated_rank`, for the feasible rows.
        method: as in `nondominated_rank`.
        pair: optional `pair_order(f)` (two objectives), when the caller sorts f anyway.

    Returns:
        (N,) int32 front indices.
    """
    n = f.shape[0]
    valid = all_columns(jnp.isfinite(f)) & ~excluded
    if violation is None:
        rank, n_fronts, any_unranked = _peel(f, valid, n if n_stop is None else n_stop, method,
                                             pair)
        rank = jnp.where(valid & (rank < 0), n_fronts, rank)
        return jnp.where(valid, rank, n_fronts + any_unranked).astype(jnp.int32)
    valid = valid & ~jnp.isnan(violation)
    feasible = valid & (violation <= 0)
    infeasible = valid & (violation > 0)
    rank, n_fronts, any_unranked = _peel(f, feasible, n if n_stop is None else n_stop, method,
                                         pair)
    rank = jnp.where(feasible & (rank < 0), n_fronts, rank)
    base = n_fronts + any_unranked
    # Dense rank of the violation among infeasible rows: equal violations share a front.
    v = jnp.where(infeasible, violation, jnp.inf)
    order = lexsort((v,))
    v_sorted = v[order]
    new_level = jnp.concatenate([jnp.ones(1, bool), v_sorted[1:] != v_sorted[:-1]])
    level_sorted = jnp.cumsum(new_level) - 1
    level = jnp.zeros(n, jnp.int32).at[order].set(level_sorted.astype(jnp.int32))
    # Infeasible rows sort first (the others at +inf, with any infeasible one at +inf), so
    # the highest infeasible level sits at position n_infeasible - 1.
    n_infeasible = jnp.sum(infeasible, dtype=jnp.int32)
    n_levels = jnp.where(
        n_infeasible > 0, level_sorted[jnp.maximum(n_infeasible - 1, 0)].astype(jnp.int32) + 1, 0
    )
    rank = jnp.where(infeasible, base + level, rank)
    return jnp.where(valid, rank, base + n_levels).astype(jnp.int32)
