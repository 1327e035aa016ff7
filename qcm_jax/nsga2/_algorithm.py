"""NSGA-II (Deb et al. 2002): state, `init`, `step` and the `minimize` driver.

The state is a NamedTuple of plain arrays (the PRNG key as raw uint32 key data), so it can be
saved with `state_to_arrays` / `numpy.savez` and read back with `state_from_arrays`; `step`
is a pure function of it, compiled once per (objective, constraints, options, shapes).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from qcm_jax.programs import Program  # a jit whose executables later processes load

from ._columns import all_columns, any_columns
from ._crowding import crowding_distance
from ._indicators import indicators_of_sorted_pairs, spread
from ._order import lexsort, pair_order, subset_order
from ._random import THREEFRY_UNROLLED
from ._selection import duplicate_rows, mating_pairs, survivors, tournament_from_bits
from ._sorting import constrained_rank, nondominated_rank
from ._variation import (
    _default_prob_var,
    gaussian_from_bits,
    gaussian_noise,
    one_fifth_rule,
    polynomial_from_bits,
    sbx_rows_from_bits,
    self_adapted_sigma,
    uniform_from_bits,
)

__all__ = [
    "Options", "State", "History", "Result", "init", "step", "MUTATIONS", "DEFAULT_MUTATION",
    "CHUNK",
]

MUTATIONS = ("polynomial", "gaussian_one_fifth", "gaussian_self_adaptive", "mixed")
# Chosen on the whole peer suite (benchmarks/README.md, `bench_nsga2.py --suite`, 20 seeds):
# "mixed" reaches >= 99 % of pymoo's mean hypervolume on all 14 problems and no seed falls
# below 97 % of it; "gaussian_one_fifth" alone lost DTLZ3 (a seed stuck on a local front) and
# "gaussian_self_adaptive" ZDT4. pymoo's own default is "polynomial".
DEFAULT_MUTATION = "mixed"
# "mixed": a quarter of the mutated offspring get evosax's Gaussian (two bits of the
# offspring's word, both set), the rest PM. The Gaussian's standard deviation is MIXED_SPREAD
# times the parents' standard deviation of each variable: large along the variables the
# population still spreads over (the position on a front), small along those it has converged
# on, so it refines where PM's range-scaled steps rarely do (DTLZ3's last 1e-4 of its distance
# variables), and shrinks only as the population itself contracts. A larger share of it, or
# steps smaller than the spread, converges faster into whatever basin the population is in,
# and DTLZ1 seeds then stay on a local front: with a half share, 1 in 20 at 1 spread and 1 in
# 40 at 2; with a one-fifth-rule step spread over 16 octaves below it, 2 in 40. The
# one-fifth-rule Gaussian that "mixed" used before (half the offspring, step >= 5 % of the
# range) left DTLZ3's distance variables unrefined (a seed at 96.8 % of pymoo's mean) and a
# held-out DTLZ1 seed at 90.6 %.
MIXED_GAUSSIAN_SHARE_BITS = 0b11
MIXED_SPREAD = 2.0
# Constrained problems, "mixed" only (benchmarks/README.md, "OSY: a reserved infeasible share
# and bound snapping from the front's extremes"). In 58 of 1,000 OSY seeds the front stopped
# short of its end, which lies on variable bounds that PM and the Gaussian approach only
# geometrically: so a mutated variable of a child of the first front's extremes lands on the
# bound it moved toward with probability 1/4 (two spare low bits of its mutation word); OSY,
# seeds 0-999: 54 -> 11 seeds below 97 % of pymoo's mean. Snapping is not used without
# constraints: on DTLZ1 (seeds 0-199) it left 3 seeds on a local front (the default without
# it: none; the default's seeds 200-599: 3). In 7 of 1,000 seeds feasibility-first survival
# lost a region for good (the infeasible points near x1 = 5 of the first generations all died
# before one became feasible); keeping a tenth of the survivors for the best infeasible rows
# (Ray et al.'s IDEA: `infeasible_reserve=0.1`) removes that too (with snapping 4 seeds of
# 1,000 below 97 %), but costs every constrained front a tenth of its points and 0.05-0.6 % of
# its hypervolume (the constrained suspension study's, against the dense grid: 1.0027 ->
# 1.0023 over GA seeds 0-3), so it is an option, off by default.
MIXED_INFEASIBLE_RESERVE = 0.0
MIXED_EXTREME_SNAP_BITS = 0b11


@dataclasses.dataclass(frozen=True)
class Options:
    """Static settings of NSGA-II (hashable: part of the compilation cache key).

    Attributes:
        mutation: one of `MUTATIONS`: "polynomial" (pymoo's PM), "gaussian_one_fifth"
            (evosax's Gaussian, one global step by the one-fifth rule),
            "gaussian_self_adaptive" (per-individual log-normal step), "mixed" (the default:
            each mutated offspring gets PM (3/4) or evosax's Gaussian (1/4) with a standard
            deviation of MIXED_SPREAD times the parents' standard deviation of each variable;
            PM's range-scaled steps explore as pymoo's, the Gaussian refines the variables the
            population has converged on).
        pareto_fraction: None for plain NSGA-II, or p in (0, 1] for controlled elitism
            (at most the fraction p of the population on the first front; MATLAB uses 0.35).
        crossover_prob: probability that a mating uses SBX (pymoo: 0.9).
        crossover_eta: SBX distribution index (pymoo: 15).
        mutation_eta: polynomial-mutation distribution index (pymoo: 20).
        mutation_prob: probability of mutating each variable; None: min(0.5, 1 / n_var).
        mutation_individual_prob: probability that an offspring is mutated at all (pymoo's
            `PM(prob=0.9)`, its NSGA-II default: a tenth of the offspring skip mutation).
        sigma_init: initial Gaussian step, as a fraction of each variable's range.
        eliminate_duplicates: place offspring identical to another individual last.
        refill_duplicates: re-mate offspring that duplicate a parent or an earlier offspring,
            as pymoo's NSGA-II does (`_refill`: a second batch of variation per generation,
            evaluated only where it fills a place); None: on for "polynomial" (pymoo's
            operators, so that mode is pymoo's algorithm), off for the others (their suite
            results do not need it, and it costs ~15-20 % of a pop-100 generation). Needs
            eliminate_duplicates.
        infeasible_reserve: with constraints and plain survival, the fraction of the
            survivors reserved for the best infeasible rows (`_reserve_infeasible`); None:
            MIXED_INFEASIBLE_RESERVE (0, off) for "mixed", 0 for the others (so
            "polynomial" stays pymoo's algorithm).
        snap_extremes: with constraints, a mutated variable of a child of an extreme of the
            first front lands on the bound it moved toward with probability 1/4
            (`_snap_extremes`); None: on for "mixed", off for the others.
    """

    mutation: str = DEFAULT_MUTATION
    pareto_fraction: float | None = None
    crossover_prob: float = 0.9
    crossover_eta: float = 15.0
    mutation_eta: float = 20.0
    mutation_prob: float | None = None
    mutation_individual_prob: float = 0.9
    sigma_init: float = 0.1
    eliminate_duplicates: bool = True
    refill_duplicates: bool | None = None
    infeasible_reserve: float | None = None
    snap_extremes: bool | None = None

    @property
    def reserve_fraction(self) -> float:
        """`infeasible_reserve` resolved."""
        if self.infeasible_reserve is None:
            return MIXED_INFEASIBLE_RESERVE if self.mutation == "mixed" else 0.0
        return float(self.infeasible_reserve)

    @property
    def snaps(self) -> bool:
        """`snap_extremes` resolved."""
        if self.snap_extremes is None:
            return self.mutation == "mixed"
        return bool(self.snap_extremes)

    @property
    def refills(self) -> bool:
        """Whether duplicates are re-mated (`refill_duplicates` resolved)."""
        if not self.eliminate_duplicates:
            return False
        if self.refill_duplicates is None:
            return self.mutation == "polynomial"
        return bool(self.refill_duplicates)


class State(NamedTuple):
    """Population and bookkeeping of one NSGA-II run (all plain arrays).

    Attributes:
        x: (pop, n_var) decision variables.
        f: (pop, n_obj) objectives.
        violation: (pop,) sum of positive constraint values (0 = feasible).
        rank: (pop,) int32 front index (0 = best).
        crowding: (pop,) crowding distance within the front.
        sigma: (pop,) Gaussian mutation step as a fraction of the range (used by the
            "gaussian_*" mutations only; "mixed" scales its Gaussian by the population).
        key: (2,) uint32 raw PRNG key data.
        generation: () int32, generations done.
        lower, upper: (n_var,) bounds.
        ref_point: (n_obj,) hypervolume reference point, fixed for the run.
        hypervolume, n_fronts, spread: () indicators of this population (hypervolume of the
            feasible points against `ref_point`: exact, under jit, for 2 objectives; for more,
            the compiled step leaves NaN and `minimize` fills it in on the host, in float64
            by `nsga2.hypervolume`, in every state it returns or passes to a callback).
    """

    x: jax.Array
    f: jax.Array
    violation: jax.Array
    rank: jax.Array
    crowding: jax.Array
    sigma: jax.Array
    key: jax.Array
    generation: jax.Array
    lower: jax.Array
    upper: jax.Array
    ref_point: jax.Array
    hypervolume: jax.Array
    n_fronts: jax.Array
    spread: jax.Array


class History(NamedTuple):
    """Indicators after each generation run by one `minimize` call, (n_run,) numpy arrays
    (the hypervolume exact for any number of objectives; see `State`)."""

    generation: np.ndarray
    hypervolume: np.ndarray
    n_fronts: np.ndarray
    spread: np.ndarray


class Result(NamedTuple):
    """Outcome of `minimize`.

    Attributes:
        x: (n_front, n_var) the final first front without duplicates, sorted by f[:, 0].
        f: (n_front, n_obj) its objectives.
        violation: (n_front,) its constraint violations (all 0 when any point is feasible).
        history: per-generation indicators.
        state: the final state (pass it back as `state=` to continue).
    """

    x: np.ndarray
    f: np.ndarray
    violation: np.ndarray
    history: History
    state: State


def _evaluate(x, objective, constraints, args):
    f = jnp.asarray(objective(x, *args)).astype(x.dtype)
    if constraints is None:
        return f, jnp.zeros(x.shape[0], x.dtype)
    g = jnp.asarray(constraints(x, *args)).astype(x.dtype)
    return f, jnp.sum(jnp.maximum(g, 0.0), axis=1)


def _count_distinct(rank, ascending):
    """Number of distinct front indices; ranks lie in [0, 2 * pop] by construction.
    ascending: the ranks are sorted (plain NSGA-II's survivors are)."""
    if ascending:
        return 1 + jnp.sum(rank[1:] != rank[:-1], dtype=jnp.int32)
    present = jnp.zeros(2 * rank.shape[0] + 1, bool).at[rank].set(True)
    return jnp.sum(present, dtype=jnp.int32)


def _indicators(f, violation, rank, ref_point, order=None, ascending=False):
    """(hypervolume, n_fronts, spread) of a population; order: its (f1, f2) order when
    the caller has it (two objectives), ascending: its ranks are sorted."""
    valid = all_columns(jnp.isfinite(f))
    feasible = valid & (violation <= 0)
    first = (rank == (rank[0] if ascending else jnp.min(rank))) & valid
    if f.shape[1] == 2:
        # One sort by (f1, f2) serves both indicators.
        if order is None:
            order = lexsort((f[:, 1], f[:, 0]))
        hv, spr = indicators_of_sorted_pairs(f[order], ref_point, feasible[order], first[order])
    else:
        hv = jnp.full((), jnp.nan, f.dtype)
        spr = spread(f, first)
    return hv, _count_distinct(rank, ascending), spr.astype(f.dtype)


def _rank_and_crowd(f, violation, excluded, n_stop, has_constraints, pair=None):
    rank = constrained_rank(f, violation if has_constraints else None, excluded, n_stop=n_stop,
                            pair=pair)
    # Front indices lie in [0, N] (`constrained_rank`): their sorts take N.bit_length() bits.
    return rank, crowding_distance(f, rank, max_rank=f.shape[0])


def _default_ref_point(f):
    """Nadir + 10 % of the (nadir - ideal) range of the finite rows; + 1 where that range is 0."""
    valid = all_columns(jnp.isfinite(f))
    nadir = jnp.max(jnp.where(valid[:, None], f, -jnp.inf), axis=0)
    ideal = jnp.min(jnp.where(valid[:, None], f, jnp.inf), axis=0)
    span = nadir - ideal
    return nadir + jnp.where(span > 0, 0.1 * span, 1.0)


def _blank_state(key_data, lower, upper, ref_point, pop_size, n_obj, sigma_init):
    """A generation -1 state: placeholder parents that the first `_step` replaces.

    The first step samples the initial population instead of breeding (see `_step`), so the
    objective is traced and compiled once, inside the step, not a second time for `init`.
    Built in numpy (the first compiled call takes the arrays): a dozen eager jnp calls were
    ~0.5 ms of every `minimize` call.
    """
    lower, upper = np.asarray(lower), np.asarray(upper)
    dtype = lower.dtype
    return State(
        x=np.broadcast_to(lower, (pop_size, lower.shape[0])),
        f=np.full((pop_size, n_obj), np.nan, dtype),
        violation=np.zeros(pop_size, dtype),
        rank=np.zeros(pop_size, np.int32),
        crowding=np.zeros(pop_size, dtype),
        sigma=np.full(pop_size, sigma_init, dtype),
        key=np.asarray(key_data, np.uint32),
        generation=np.full((), -1, np.int32),
        lower=lower,
        upper=upper,
        ref_point=np.full(n_obj, np.nan, dtype) if ref_point is None
        else np.asarray(ref_point, dtype),
        hypervolume=np.zeros((), dtype),
        n_fronts=np.zeros((), np.int32),
        spread=np.zeros((), dtype),
    )


class _Draws(NamedTuple):
    """A generation's randomness: raw key data, uniform words and Gaussian-mutation noise."""

    next_key: jax.Array  # (2,) the next generation's key
    sigma_key: jax.Array  # (2,) self-adaptive step sizes
    bits: jax.Array  # (n_words,) uint32
    noise: jax.Array  # (n_batches * pop, n_var) N(0, 1) from evosax, or (0,) for PM alone


def _batches(options) -> int:
    """Batches of offspring bred per generation: 2 when duplicates are re-mated (pymoo)."""
    return 2 if options.refills else 1


def _breeding_bit_sizes(pop_size, n_var):
    """Uniform words of one batch of N offspring: tournament (two permutations and the tie
    coins), mating, SBX, mutation (and the first sample), which offspring mutate."""
    half = pop_size // 2
    return (3 * pop_size, half, half * n_var, pop_size * n_var, pop_size)


def _bit_sizes(pop_size, n_var, options):
    """Uniform words of one generation: the first batch, the survival ties, then the second
    batch when duplicates are re-mated (last, so the others' words do not depend on it)."""
    batch = _breeding_bit_sizes(pop_size, n_var)
    return batch + (2 * pop_size,) + batch * (_batches(options) - 1)


def _wrap(key_data):
    # Same stream as jax's default threefry, unrolled so that it fuses (see _random.py).
    return jax.random.wrap_key_data(key_data, impl=THREEFRY_UNROLLED)


def _draws(keys, pop_size, n_var, options) -> _Draws:
    """A generation's randomness from its (next, bits, normal, sigma) raw keys, (4, 2)."""
    # All uniform words of a generation in one draw.
    n_words = sum(_bit_sizes(pop_size, n_var, options))
    bits = jax.random.bits(_wrap(keys[1]), (n_words,), jnp.uint32)
    if options.mutation == "polynomial":
        noise = jnp.zeros((0,), jnp.float32)
    else:
        noise = gaussian_noise(_wrap(keys[2]), (_batches(options) * pop_size, n_var))
    return _Draws(keys[0], keys[3], bits, noise)


def _snap_extremes(state, mate_1, mate_2, bits_mutate, crossed, polynomial, gaussian,
                   noise, prob_var):
    """Bound snapping for the children of the first front's extremes (constrained problems).

    A variable that PM or the Gaussian mutates, in a child whose own parent (row k's parent of
    mating k mod N/2) is an extreme of the first front (+inf crowding), lands on the bound it
    moved toward (PM: its direction draw; the Gaussian: the noise's sign) when the two low
    bits of its mutation word are set (probability 1/4; `uniform_from_bits` reads bits 8-31).

    Why: OSY's front ends on bounds (x3 = 5 at x5 = 1, then x5 = 5), which PM approaches only
    geometrically; only the f1-extreme's own children extend it there, so without this the
    front stopped at the CD/BC junction in 58 of 1,000 seeds (snapping every mutated
    variable with probability 1/16 removed those but lost DTLZ1 seeds; from the extremes
    only, 11 seeds of 1,000 end below 97 % of pymoo's mean, 4 with the infeasible reserve,
    benchmarks/README.md).

    Returns:
        (polynomial, gaussian), snapped.
    """
    extreme = (state.rank == jnp.min(state.rank)) & jnp.isinf(state.crowding)
    own = jnp.concatenate([mate_1, mate_2])
    mask = jnp.uint32(MIXED_EXTREME_SNAP_BITS)
    r = uniform_from_bits(bits_mutate, crossed.dtype)
    hit = (r < prob_var) & ((bits_mutate & mask) == mask) & extreme[own][:, None]
    snapped_pm = jnp.where(r / prob_var <= 0.5, state.lower, state.upper)
    snapped_gaussian = jnp.where(noise < 0, state.lower, state.upper)
    return (jnp.where(hit, snapped_pm, polynomial), jnp.where(hit, snapped_gaussian, gaussian))


def _breed(state, bits, noise, key_sigma, options, constrained=False):
    """N offspring of the population: tournaments, SBX, mutation (pymoo's Mating._do).

    Args:
        state: the parents.
        bits: the batch's uint32 words, `_breeding_bit_sizes` of them.
        noise: (N, n_var) N(0, 1) for the Gaussian mutations (unused by PM).
        key_sigma: PRNG key of the self-adaptive steps.
        constrained: the problem has constraints (`_snap_extremes` applies only then).

    Returns:
        (children (N, n_var), their Gaussian steps (N,), the mutation words (N, n_var) uint32,
        which also draw generation 0's sample).
    """
    pop_size, n_var = state.x.shape
    half = pop_size // 2
    bits_select, bits_mating, bits_cross, bits_mutate, bits_individual = jnp.split(
        bits, np.cumsum(_breeding_bit_sizes(pop_size, n_var))[:-1].tolist()
    )
    winners = tournament_from_bits(
        bits_select.reshape(3, pop_size), state.f, state.violation, state.crowding
    )
    mate_1, mate_2 = mating_pairs(winners)

    def cross(own, other, bits_mating, bits_cross):
        return sbx_rows_from_bits(
            bits_mating, bits_cross.reshape(half, n_var), own, other, state.lower,
            state.upper, prob=options.crossover_prob, eta=options.crossover_eta,
        )

    # Mating k's children in rows k and k + N/2: each row's own parent, then its mate. The
    # crossover runs in a conditional that is always taken (generations start at -1): a
    # fusion boundary (XLA:CPU drops optimization_barrier before fusing), so the children are
    # computed once, from parents gathered beforehand, and stored. Fused with the parents'
    # gathers and the two children's concatenation, XLA:CPU ran SBX as one scalar loop
    # (~40-80 us at pop 100 and 12 variables, ~5 us now); without the boundary it recomputes
    # the children inside every consumer, the objective's reductions among them, whose last
    # bits then differ from those of the runs before.
    own = state.x[jnp.concatenate([mate_1, mate_2])]
    other = state.x[jnp.concatenate([mate_2, mate_1])]
    crossed = lax.cond(state.generation >= -1, cross, lambda *a: jnp.zeros_like(a[0]),
                       own, other, bits_mating, bits_cross)
    bits_mutate = bits_mutate.reshape(pop_size, n_var)
    sigma_children = jnp.concatenate([state.sigma[mate_1], state.sigma[mate_2]])
    if options.mutation == "gaussian_self_adaptive":
        sigma_mates = jnp.concatenate([state.sigma[mate_2], state.sigma[mate_1]])
        sigma_children = self_adapted_sigma(
            key_sigma, sigma_children, sigma_mates, tau=1.0 / np.sqrt(n_var)
        )
    if options.mutation in ("polynomial", "mixed"):
        polynomial = polynomial_from_bits(
            bits_mutate, crossed, state.lower, state.upper, eta=options.mutation_eta,
            prob_var=options.mutation_prob,
        )
    if options.mutation != "polynomial":
        sigma_mutation, scale = sigma_children, None
        if options.mutation == "mixed":
            sigma_mutation = jnp.full_like(sigma_children, MIXED_SPREAD)
            scale = jnp.std(state.x, axis=0)  # (n_var,) the parents' spread
        gaussian = gaussian_from_bits(
            noise, bits_mutate, crossed, sigma_mutation, state.lower, state.upper,
            prob_var=options.mutation_prob, scale=scale,
        )
    if constrained and options.snaps and options.mutation == "mixed":
        polynomial, gaussian = _snap_extremes(
            state, mate_1, mate_2, bits_mutate, crossed, polynomial, gaussian, noise,
            _default_prob_var(n_var, options.mutation_prob))
    if options.mutation == "polynomial":
        children = polynomial
    elif options.mutation == "mixed":
        # Bits 0-1 of the offspring's word (`uniform_from_bits` reads bits 8-31) pick the kind.
        use_gaussian = (bits_individual & MIXED_GAUSSIAN_SHARE_BITS) == MIXED_GAUSSIAN_SHARE_BITS
        children = jnp.where(use_gaussian[:, None], gaussian, polynomial)
    else:
        children = gaussian
    # pymoo's Mutation.do: an offspring keeps its mutation with probability `prob` (0.9).
    mutated = uniform_from_bits(bits_individual, state.x.dtype) < options.mutation_individual_prob
    children = jnp.where(mutated[:, None], children, crossed)
    return children, sigma_children, bits_mutate


def _refill(x, children, sigma_children, spares, sigma_spares):
    """pymoo's re-mating of duplicates (`InfillCriterion.do`), with one batch of spares.

    pymoo breeds again, up to 100 times, until it has N offspring that differ from every
    parent and from each other. Here the first batch's offspring that duplicate a parent or
    an earlier offspring give their places to the first unique `spares` (a second batch bred
    the same way, taken sibling by sibling as pymoo takes its smaller batches), in order:
    offspring = (the unique first-batch ones, then the unique spares)[:N]. Places that even
    the spares cannot fill (more than about half the offspring copies) keep duplicates.

    Args:
        x: (N, n_var) parents; children, spares: (N, n_var); sigma_*: (N,) their steps.

    Returns:
        (children (N, n_var), their steps (N,), (2N,) bool duplicate flags of
        parents + children, as `duplicate_rows` of their concatenation).
    """
    pop_size = x.shape[0]
    # Sibling by sibling: pymoo's batch of k matings lists its 2k children, and its last
    # batch is cut after the places left; interleaved, the spares' prefixes are those batches.
    spares = jnp.stack(jnp.split(spares, 2), axis=1).reshape(spares.shape)
    sigma_spares = jnp.stack(jnp.split(sigma_spares, 2), axis=1).reshape(-1)
    duplicate = duplicate_rows(jnp.concatenate([x, children, spares]))
    unique = ~duplicate[pop_size:]
    # Stable partition of the 2N candidates: unique ones first, in order.
    n_unique = jnp.sum(unique, dtype=jnp.int32)
    destination = jnp.where(
        unique,
        jnp.cumsum(unique, dtype=jnp.int32) - 1,
        n_unique + jnp.cumsum(~unique, dtype=jnp.int32) - 1,
    )
    source = jnp.zeros(2 * pop_size, jnp.int32).at[destination].set(
        jnp.arange(2 * pop_size, dtype=jnp.int32)
    )[:pop_size]
    candidates = jnp.concatenate([children, spares])
    sigma_candidates = jnp.concatenate([sigma_children, sigma_spares])
    flags = jnp.concatenate([duplicate[:pop_size], ~unique[source]])
    return candidates[source], sigma_candidates[source], flags


def _reserve_infeasible(keep, f, violation, rank, crowding, eligible, tie_bits, n_reserve):
    """Plain survival with up to `n_reserve` places kept for infeasible rows (IDEA-like).

    Ray, Singh, Isaacs & Smith's infeasibility driven EA keeps a share of the population for
    the best infeasible solutions, ranked by non-domination on the objectives and the
    violation. Here: the infeasible eligible rows are ranked by Pareto fronts of (f,
    violation), then by crowding in that space, then by `tie_bits`; the first `n_reserve` of
    them survive, and the other places go to the rows that survival would keep (`keep`'s
    order: rank, crowding, ties) leaving out those: feasible rows first, then infeasible ones
    by violation. The survivors are returned in that order (ranks ascending). So up to
    n_reserve of the N survivors may be infeasible however many feasible rows there are, and
    the final front holds at most N - n_reserve points while that many infeasible rows exist
    (the suite's SRN and BNH lose ~0.1 % of their hypervolume to that). Cost: a dominance
    matrix of the 2N rows per generation, OSY at pop 100 0.2 -> 0.33 ms a generation.

    Why: on OSY feasibility-first survival killed every infeasible point near x1 = 5 in the
    first generations (all of them violate x1 + x2 <= 6 by >= 0.19) before one became
    feasible, and the front then lacked everything beyond f1 = -148: 7 of 1,000 seeds at
    0.54 of pymoo's mean hypervolume (pymoo: 3 of 200). With the reserve: 2 of 1,000, and
    0 with `_snap_extremes` (benchmarks/README.md).

    Args:
        keep: (N,) plain survival's indices (`survivors`), only its length is used.
        f: (2N, M) objectives; violation, rank, crowding, eligible, tie_bits: (2N,).
        n_reserve: places for infeasible rows (static).

    Returns:
        (N,) int32 indices of the survivors.
    """
    n_all, n_survive = f.shape[0], keep.shape[0]
    infeasible = eligible & (violation > 0)
    fv = jnp.concatenate([f, violation[:, None]], axis=1)
    sub = nondominated_rank(fv, active=infeasible, n_stop=n_reserve, method="matrix")
    crowd_sub = crowding_distance(fv, sub, max_rank=n_all)
    order_inf = lexsort((tie_bits, -crowd_sub, sub, (~infeasible).astype(jnp.int32)))
    reserved = jnp.zeros(n_all, bool).at[order_inf[:n_reserve]].set(True) & infeasible
    n_reserved = jnp.sum(reserved, dtype=jnp.int32)
    normal = lexsort((tie_bits, -crowding, rank))
    other_sorted = ~reserved[normal]
    take_sorted = other_sorted & (jnp.cumsum(other_sorted) <= n_survive - n_reserved)
    chosen = reserved | jnp.zeros(n_all, bool).at[normal].set(take_sorted)
    order = lexsort((tie_bits, -crowding, rank, (~chosen).astype(jnp.int32)))
    return order[:n_survive].astype(jnp.int32)


def _step(state, args, draws: _Draws, *, objective, constraints, options):
    """One generation, with its randomness `draws` drawn ahead (see `_chunk_draws`)."""
    pop_size, n_var = state.x.shape
    key_sigma = _wrap(draws.sigma_key)
    n_batch = sum(_breeding_bit_sizes(pop_size, n_var))
    bits_first = draws.bits[:n_batch]
    bits_ties = draws.bits[n_batch:n_batch + 2 * pop_size]
    noise_first = draws.noise[:pop_size] if draws.noise.size else draws.noise
    children, sigma_children, bits_mutate = _breed(
        state, bits_first, noise_first, key_sigma, options, constraints is not None
    )
    # Generation -1 -> 0 (inside `init`): the "offspring" are the uniform initial sample and
    # the placeholder parents (NaN objectives) all lose the survival.
    first = state.generation < 0

    def or_sample(children, sigma_children, bits_mutate):
        sample = state.lower + uniform_from_bits(bits_mutate, state.x.dtype) * (
            state.upper - state.lower
        )
        return jnp.where(first, sample, children), jnp.where(first, state.sigma, sigma_children)

    children, sigma_children = or_sample(children, sigma_children, bits_mutate)
    if options.refills:
        spares, sigma_spares, bits_mutate_spares = _breed(
            state,
            draws.bits[n_batch + 2 * pop_size:],
            draws.noise[pop_size:] if draws.noise.size else draws.noise,
            jax.random.fold_in(key_sigma, 1),
            options,
            constraints is not None,
        )
        # In generation 0 the spares are a second sample (pymoo re-samples duplicates too).
        spares, sigma_spares = or_sample(spares, sigma_spares, bits_mutate_spares)
        children, sigma_children, duplicate = _refill(
            state.x, children, sigma_children, spares, sigma_spares
        )
    f_children, violation_children = _evaluate(children, objective, constraints, args)
    ref_point = jnp.where(
        first & any_columns(jnp.isnan(state.ref_point)[None])[0],
        _default_ref_point(f_children),
        state.ref_point,
    )

    # Elitist (mu + lambda) survival over parents followed by offspring.
    x_all = jnp.concatenate([state.x, children])
    f_all = jnp.concatenate([state.f, f_children])
    violation_all = jnp.concatenate([state.violation, violation_children])
    sigma_all = jnp.concatenate([state.sigma, sigma_children])
    if options.refills:
        excluded = duplicate
    elif options.eliminate_duplicates:
        excluded = duplicate_rows(x_all)
    else:
        excluded = jnp.zeros(2 * pop_size, bool)
    controlled = options.pareto_fraction is not None
    n_stop = None if controlled else pop_size
    # Two objectives: one (f1, f2) sort of parents and offspring serves the fronts and the
    # survivors' indicators.
    pair = pair_order(f_all) if f_all.shape[1] == 2 else None
    rank, crowding = _rank_and_crowd(
        f_all, violation_all, excluded, n_stop, constraints is not None, pair
    )
    eligible = ~excluded & all_columns(jnp.isfinite(f_all)) & ~jnp.isnan(violation_all)
    keep = survivors(rank, crowding, pop_size, options.pareto_fraction, eligible, bits_ties,
                     max_rank=2 * pop_size)
    n_reserve = int(options.reserve_fraction * pop_size)
    if constraints is not None and not controlled and n_reserve > 0:
        keep = _reserve_infeasible(keep, f_all, violation_all, rank, crowding, eligible,
                                   bits_ties, n_reserve)

    sigma = sigma_all[keep]
    if options.mutation == "gaussian_one_fifth":
        success_rate = jnp.mean(keep >= pop_size, dtype=sigma.dtype)
        sigma = jnp.where(first, sigma, one_fifth_rule(sigma, success_rate))
    x, f, violation = x_all[keep], f_all[keep], violation_all[keep]
    rank, crowding = rank[keep], crowding[keep]
    hv, n_fronts, spr = _indicators(
        f, violation, rank, ref_point, order=None if pair is None else subset_order(pair, keep),
        ascending=not controlled,  # plain survival keeps whole fronts in order
    )
    return State(
        x=x,
        f=f,
        violation=violation,
        rank=rank,
        crowding=crowding,
        sigma=sigma,
        key=draws.next_key,
        generation=state.generation + 1,
        lower=state.lower,
        upper=state.upper,
        ref_point=ref_point,
        hypervolume=hv,
        n_fronts=n_fronts,
        spread=spr,
    )


# Generations per compiled call. Every generation, whoever drives it (`minimize` with or
# without a callback, `init`, `step`, a resumed run), runs inside this one compiled scan: XLA
# may fuse a step differently inside a loop than at top level, so this is what makes a run's
# numbers independent of how it is driven. Padding steps beyond `n_active` are skipped.
CHUNK = 16


def _record(state):
    return state.generation, state.hypervolume, state.n_fronts, state.spread


# The fields a chunk stacks, generation by generation (the bounds never change).
_STACKED = tuple(name for name in State._fields if name not in ("lower", "upper"))


def _pack(state: State) -> tuple[jax.Array, ...]:
    """The state's changing fields as one flat vector per dtype (float, int32, uint32).

    A scan that stacks three arrays per generation, not fourteen, compiles three kernels to
    write them, not fourteen (and as many to allocate). Bitcasting all to one uint32 vector
    cost a kernel per bitcast on XLA:CPU.
    """
    groups: dict = {}
    for name in _STACKED:
        value = getattr(state, name)
        groups.setdefault(value.dtype, []).append(value.reshape(-1))
    return tuple(jnp.concatenate(groups[dtype]) for dtype in sorted(groups, key=str))


def _unpack(packed: Any, like: State) -> State:
    """`_pack`ed rows, (k, n_values) each, back to a State of (k, ...) numpy arrays, on the
    host; `like` gives the fields' shapes and dtypes, and the bounds."""
    dtypes = sorted({getattr(like, name).dtype for name in _STACKED}, key=str)
    packed = {dtype: np.asarray(rows) for dtype, rows in zip(dtypes, packed)}
    k = next(iter(packed.values())).shape[0]
    fields, offset = {}, dict.fromkeys(dtypes, 0)
    for name in State._fields:
        value = getattr(like, name)
        shape = (k, *value.shape)
        if name not in _STACKED:
            fields[name] = np.broadcast_to(np.asarray(value), shape)
            continue
        start = offset[value.dtype]
        fields[name] = packed[value.dtype][:, start:start + value.size].reshape(shape)
        offset[value.dtype] = start + value.size
    return State(**fields)


@partial(Program, static_argnames=("pop_size", "n_var", "options"))
def _chunk_draws(key_data, *, pop_size, n_var, options) -> _Draws:
    """The randomness of CHUNK generations, (CHUNK, ...) each, along the key chain they follow.

    Drawn ahead of the generations, in a call of its own: drawn inside the step (or inside the
    same compiled call, from which XLA sinks it back into the loop), the cheap integer hashing
    was fused into every consumer and recomputed there, ~100 µs a generation at pop 100.
    """

    def split(key_data, _):  # the key chain: cheap and sequential
        keys = jax.random.key_data(jax.random.split(_wrap(key_data), 4))
        return keys[0], keys

    _, keys = lax.scan(split, key_data, None, length=CHUNK)  # (CHUNK, 4, 2)
    # The draws themselves, batched: one small program (unrolled 16 times, it took ~5 s to
    # compile).
    return jax.vmap(lambda k: _draws(k, pop_size, n_var, options))(keys)


@partial(Program, static_argnames=("objective", "constraints", "options"))
def _run_chunk(state, n_active, draws, args, *, objective, constraints, options):
    """Run min(n_active, CHUNK) generations; returns (last state, every state `_pack`ed,
    (CHUNK, n_values) per dtype: `_unpack` them)."""

    def body(state, xs):
        i, draws = xs
        state = lax.cond(
            i < n_active,
            lambda s: _step(s, args, draws, objective=objective, constraints=constraints,
                            options=options),
            lambda s: s,
            state,
        )
        return state, _pack(state)

    return lax.scan(body, state, (jnp.arange(CHUNK), draws))


def _advance(state, n_active, args, *, objective, constraints, options):
    """`_run_chunk` with its draws: the one way every generation is run."""
    pop_size, n_var = state.x.shape
    draws = _chunk_draws(state.key, pop_size=pop_size, n_var=n_var, options=options)
    return _run_chunk(state, n_active, draws, args, objective=objective,
                      constraints=constraints, options=options)


def init(
    key: jax.Array,
    objective: Callable[..., jax.Array],
    lower: Any,
    upper: Any,
    *,
    pop_size: int = 100,
    constraints: Callable[..., jax.Array] | None = None,
    args: tuple = (),
    ref_point: Any = None,
    options: Options = Options(),
    dtype: Any = jnp.float32,
) -> State:
    """First population: uniform in [lower, upper], evaluated, ranked and crowded.

    Args:
        key: a PRNG key (`jax.random.key(seed)`, or raw uint32 key data).
        objective: `objective(x, *args)` maps (pop, n_var) to (pop, n_obj), jittable.
        lower, upper: (n_var,) bounds.
        pop_size: population size (even, >= 4).
        constraints: optional `constraints(x, *args)` -> (pop, n_con), g <= 0 feasible.
        args: extra (pytree) arguments for objective and constraints; changing their values
            does not recompile.
        ref_point: (n_obj,) hypervolume reference point; None: nadir of this population plus
            10 % of its nadir - ideal range.
        options: static settings.
        dtype: float dtype of the population (float64 needs `jax_enable_x64`).

    Returns:
        The generation-0 `State`. Inputs are not validated here; `minimize` validates.
        This compiles `step` (the initial population is evaluated by a first step).
    """
    key = jnp.asarray(key)
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        key = jax.random.key_data(key)
    lower = jnp.asarray(lower, dtype)
    upper = jnp.asarray(upper, dtype)
    args = tuple(args)
    probe = jax.ShapeDtypeStruct((pop_size, lower.shape[0]), lower.dtype)
    n_obj = jax.eval_shape(objective, probe, *args).shape[1]  # cached per function
    blank = _blank_state(key, lower, upper, ref_point, pop_size, n_obj, options.sigma_init)
    return step(blank, objective, constraints=constraints, args=args, options=options)


def step(
    state: State,
    objective: Callable[..., jax.Array],
    *,
    constraints: Callable[..., jax.Array] | None = None,
    args: tuple = (),
    options: Options = Options(),
) -> State:
    """One generation: tournament, SBX, mutation, evaluation, (mu + lambda) survival.

    Compiled once per (objective, constraints, options, array shapes); pass the same function
    objects to reuse the compiled step. It runs the same compiled code as `minimize` (a chunk
    of `CHUNK` generations with one active), so a loop of `step` calls gives exactly
    `minimize`'s numbers, at 2-3x its time per generation; `minimize` with a callback is as
    fast as without one.
    """
    state, _ = _advance(
        state, 1, tuple(args), objective=objective, constraints=constraints, options=options
    )
    return state
