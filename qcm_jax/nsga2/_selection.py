"""Mating selection, duplicate elimination and elitist survival for NSGA-II."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

from ._columns import all_columns, any_columns
from ._order import argsort_bits, lexsort

__all__ = ["binary_tournament", "mating_pairs", "duplicate_rows", "survivors"]


def binary_tournament(
    key: jax.Array, f: jax.Array, violation: jax.Array, crowding: jax.Array
) -> jax.Array:
    """Indices of N tournament winners, pymoo's NSGA-II rule (`comp_by_dom_and_crowding`).

    As in pymoo, the competitors are two random permutations of the population laid end to
    end, so every individual enters exactly two tournaments. Then, as pymoo's
    `binary_tournament` (not the crowded-comparison operator of Deb et al. 2002, sec. III-C,
    which compares front ranks):

    * if either competitor is infeasible, the smaller violation wins, a tie at random;
    * otherwise the one that Pareto-dominates the other wins (two members of different
      fronts that do not dominate each other are not told apart by rank), else the larger
      crowding distance, a tie (e.g. two extremes at +inf) at random.

    Rows with a non-finite objective or a NaN violation count as infinitely violating.

    Args:
        key: PRNG key.
        f: (N, M) objectives.
        violation: (N,) constraint violation, 0 when feasible.
        crowding: (N,) crowding distance.

    Returns:
        (N,) int32 indices into the population.
    """
    bits = jax.random.bits(key, (3, f.shape[0]), jnp.uint32)
    return tournament_from_bits(bits, f, violation, crowding)


def tournament_from_bits(
    bits: jax.Array, f: jax.Array, violation: jax.Array, crowding: jax.Array
) -> jax.Array:
    """`binary_tournament` on pre-drawn (3, N) uint32 bits.

    Rows 0 and 1 sort into the two permutations (ties between equal sort keys keep index
    order, harmless at the key widths used, see `argsort_bits`); the top bit of row 2 is the
    coin of tournament i's tie.
    """
    n, n_obj = f.shape
    # The two permutations laid end to end: tournament i is competitor 2i against 2i + 1.
    competitors = argsort_bits(bits[:2]).reshape(n, 2)
    a, b = competitors[:, 0], competitors[:, 1]
    coin = (bits[2] >> 31) == 1
    valid = all_columns(jnp.isfinite(f)) & ~jnp.isnan(violation)
    cv = jnp.where(valid, violation, jnp.inf)
    # One gather of everything a tournament reads (one kernel, not six).
    table = jnp.concatenate([f, cv[:, None], crowding[:, None]], axis=1)
    pairs = table[competitors]  # (n, 2, n_obj + 2)
    f_a, f_b = pairs[:, 0, :n_obj], pairs[:, 1, :n_obj]
    cv_a, cv_b = pairs[:, 0, n_obj], pairs[:, 1, n_obj]
    c_a, c_b = pairs[:, 0, n_obj + 1], pairs[:, 1, n_obj + 1]
    by_violation = jnp.where(cv_a == cv_b, coin, cv_a < cv_b)
    a_dominates = all_columns(f_a <= f_b) & any_columns(f_a < f_b)
    b_dominates = all_columns(f_b <= f_a) & any_columns(f_b < f_a)
    by_crowding = jnp.where(c_a == c_b, coin, c_a > c_b)
    by_dominance = a_dominates | (~b_dominates & by_crowding)
    a_wins = jnp.where((cv_a > 0) | (cv_b > 0), by_violation, by_dominance)
    return jnp.where(a_wins, a, b).astype(jnp.int32)


def mating_pairs(winners: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The two parents of each mating: winners of tournaments 2k and 2k + 1, as pymoo's
    `TournamentSelection`. Their four competitors are consecutive in one permutation, so the
    parents are distinct individuals whenever N is a multiple of 4 (pairing tournaments k and
    k + N/2, from different permutations, mated an individual with itself in ~4 % of the
    matings, copies that survival then discards).

    Args:
        winners: (N,) tournament winners, N even.

    Returns:
        Two (N/2,) index arrays.
    """
    return winners[0::2], winners[1::2]


def _row_hash(x: jax.Array) -> jax.Array:
    """A 32-bit hash of each row's bit pattern, (N,) uint32; integer sums are exact."""
    bits = lax.bitcast_convert_type(x, jnp.uint32 if x.dtype.itemsize == 4 else jnp.uint64)
    if bits.dtype == jnp.uint64:
        bits = (bits ^ (bits >> 32)).astype(jnp.uint32)
    column = jnp.arange(x.shape[1], dtype=jnp.uint32)
    h = bits ^ (column * jnp.uint32(0x9E3779B9))
    h = (h ^ (h >> 16)) * jnp.uint32(0x7FEB352D)
    h = (h ^ (h >> 15)) * jnp.uint32(0x846CA68B)
    return jnp.sum(h ^ (h >> 16), axis=1, dtype=jnp.uint32)


def duplicate_rows(x: jax.Array) -> jax.Array:
    """(N,) bool, True for every row equal to an earlier row of `x` (N, n_var).

    Rows are sorted (stably) by a hash of their bits, so equal rows end up next to each other
    with the first occurrence (lowest index: parents before offspring) first; a row is a
    duplicate when it equals its predecessor in that order, so a hash collision can at worst
    miss a duplicate, never invent one. O(N log N) instead of an n_var-key sort.
    """
    n = x.shape[0]
    # A stable order of the hash: its top bits and the index in one word up to PACKED_MAX
    # rows, the whole 32 bits (two radix passes) above.
    order = argsort_bits(_row_hash(x))
    x_sorted = x[order]
    equal_prev = jnp.concatenate(
        [jnp.zeros(1, bool), jnp.all(x_sorted[1:] == x_sorted[:-1], axis=1)]
    )
    return jnp.zeros(n, bool).at[order].set(equal_prev)


def survivors(
    rank: jax.Array,
    crowding: jax.Array,
    n_survive: int,
    pareto_fraction: float | None = None,
    eligible: jax.Array | None = None,
    tie_bits: jax.Array | None = None,
    *,
    max_rank: int | None = None,
) -> jax.Array:
    """Indices of the `n_survive` rows kept by elitist (mu + lambda) survival.

    Plain NSGA-II (pareto_fraction None): whole fronts in order of rank, the front that does
    not fit cut by decreasing crowding distance; rows of equal crowding (e.g. extremes at
    +inf) in the order of `tie_bits`, a random order as pymoo's `randomized_argsort`
    (None: row order).

    Controlled elitism (Deb & Goel 2001, as in MATLAB's gamultiobj `ParetoFraction`): front k
    may hold at most n_survive * p * (1 - p)**k rows (cumulative quotas rounded down), so the
    first front keeps at most the fraction p; quota a front cannot use passes to the next;
    places still empty after the last front go to the remaining rows of the other fronts by
    (rank, crowding), and to the first front only when nothing else is left.

    Args:
        rank: (N,) int front index, N >= n_survive.
        crowding: (N,) crowding distance.
        n_survive: number of rows to keep (static).
        pareto_fraction: p in (0, 1], or None.
        eligible: (N,) bool, rows that may take a quota (not invalid, not duplicates);
            the others only fill places left at the end. None: all rows.
        tie_bits: (N,) uint32 random words, or None.
        max_rank: optional static bound: every rank lies in [0, max_rank] (NSGA-II's lie in
            [0, N]), so the sort takes max_rank.bit_length() bits of it, not 32.

    Returns:
        (n_survive,) int32 indices, best first.
    """
    n = rank.shape[0]
    rank_bits = None if max_rank is None else max(1, int(max_rank).bit_length())
    keys = (-crowding, rank) if tie_bits is None else (tie_bits, -crowding, rank)
    bits = (None,) * (len(keys) - 1) + (rank_bits,)
    order = lexsort(keys, bits=bits)
    if pareto_fraction is None:
        return order[:n_survive].astype(jnp.int32)
    # Position of each sorted row within its own front.
    r_sorted = rank[order]
    positions = jnp.arange(n)
    starts = jnp.concatenate([jnp.ones(1, bool), r_sorted[1:] != r_sorted[:-1]])
    position_in_front = positions - lax.cummax(jnp.where(starts, positions, 0))
    if eligible is None:
        eligible = jnp.ones(n, bool)
    counts = jnp.zeros(n + 1, jnp.int32).at[rank].add(eligible.astype(jnp.int32))
    fronts = jnp.arange(n + 1)
    allowance = jnp.floor(n_survive * (1.0 - (1.0 - pareto_fraction) ** (fronts + 1)))
    allowance = allowance.astype(jnp.int32)
    cumulative = jnp.cumsum(counts)
    # T_k = min(T_{k-1} + c_k, A_k) unrolled: T_k = C_k + min(0, min_{j<=k} (A_j - C_j)).
    taken = cumulative + jnp.minimum(0, lax.cummin(allowance - cumulative))
    quota = taken - jnp.concatenate([jnp.zeros(1, jnp.int32), taken[:-1]])
    eligible_sorted = eligible[order]
    chosen = (position_in_front < quota[r_sorted]) & eligible_sorted
    # Places left after the quotas go first to the other fronts, in (rank, crowding) order,
    # so that the first front exceeds its fraction only when nothing else is left.
    first_front = r_sorted == r_sorted[0]
    priority = jnp.where(
        chosen, 0, jnp.where(eligible_sorted, jnp.where(first_front, 2, 1), 3)
    )
    final = lexsort((priority,), bits=(2,))  # priorities 0-3
    return order[final[:n_survive]].astype(jnp.int32)
