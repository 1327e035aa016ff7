"""NSGA-II against brute-force numpy references, ZDT/SRN fronts, determinism and resume."""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qcm_jax import nsga2
from qcm_jax.errors import InputError
from qcm_jax.nsga2 import _problems as problems
from qcm_jax.nsga2 import _sorting
from qcm_jax.nsga2._algorithm import _run_chunk

# ---------------------------------------------------------------------------------------------
# Brute-force references (O(N^2) Python loops, written independently of the package)
# ---------------------------------------------------------------------------------------------


def brute_dominates(a, b, cv_a=0.0, cv_b=0.0):
    """Deb's constrained domination; plain Pareto dominance when both violations are 0."""
    if cv_a <= 0 and cv_b > 0:
        return True
    if cv_a > 0 and cv_b > 0:
        return cv_a < cv_b
    if cv_a > 0 and cv_b <= 0:
        return False
    return bool(np.all(a <= b) and np.any(a < b))


def brute_ranks(f, cv=None, invalid=None):
    """Peel fronts one by one; invalid rows (NaN) on one extra front at the end."""
    n = len(f)
    cv = np.zeros(n) if cv is None else cv
    invalid = ~np.all(np.isfinite(f), axis=1) if invalid is None else invalid
    dominates = [[brute_dominates(f[i], f[j], cv[i], cv[j]) for j in range(n)] for i in range(n)]
    rank = np.full(n, -1)
    remaining = [i for i in range(n) if not invalid[i]]
    front = 0
    while remaining:
        current = [j for j in remaining if not any(dominates[i][j] for i in remaining)]
        for j in current:
            rank[j] = front
        remaining = [j for j in remaining if j not in current]
        front += 1
    rank[invalid] = front
    return rank


def brute_crowding(f, rank):
    """pymoo's rule: a zero-span objective adds 0 (extremes too), fronts of <= 2 get +inf, / M."""
    f = np.where(np.isfinite(f), f, 0.0)
    distance = np.zeros(len(f))
    for r in np.unique(rank):
        members = np.flatnonzero(rank == r)
        if len(members) <= 2:
            distance[members] = np.inf
            continue
        for m in range(f.shape[1]):
            values = f[members, m]
            order = members[np.argsort(values, kind="stable")]
            span = values.max() - values.min()
            if span == 0:
                continue
            for k, i in enumerate(order):
                if k == 0 or k == len(order) - 1:
                    distance[i] = np.inf
                else:
                    distance[i] += (f[order[k + 1], m] - f[order[k - 1], m]) / span
    return distance / f.shape[1]


def brute_hypervolume(points, ref):
    """Inclusion-exclusion over all subsets of the boxes [p, ref]."""
    points = [p for p in points if np.all(p < ref)]
    total = 0.0
    for size in range(1, len(points) + 1):
        for subset in itertools.combinations(points, size):
            corner = np.max(subset, axis=0)
            total += (-1) ** (size + 1) * np.prod(ref - corner)
    return total


def random_sets(n_obj, seed):
    """Random objective sets with ties, duplicates, a single point, one front and NaN rows."""
    rng = np.random.default_rng(seed)
    sets = [rng.random((40, n_obj))]
    ties = rng.integers(0, 4, (40, n_obj)).astype(float)  # many ties and exact duplicates
    sets.append(ties)
    sets.append(rng.random((1, n_obj)))
    if n_obj == 2:
        t = np.sort(rng.random(40))
        sets.append(np.stack([t, 1.0 - t], axis=1))  # all on one front
    else:
        w = rng.random((40, n_obj))
        sets.append(w / w.sum(axis=1, keepdims=True))  # a simplex: one front
    with_nan = rng.random((40, n_obj))
    with_nan[[3, 7, 11], rng.integers(0, n_obj, 3)] = np.nan
    with_nan[5] = np.inf
    sets.append(with_nan)
    return sets


# ---------------------------------------------------------------------------------------------
# Sorting, crowding, indicators
# ---------------------------------------------------------------------------------------------


rank_jit = jax.jit(nsga2.nondominated_rank, static_argnames=("method", "n_stop"))
crowding_jit = jax.jit(nsga2.crowding_distance)


@pytest.mark.parametrize("n_obj", [2, 3])
@pytest.mark.parametrize("seed", [0, 1])
def test_ranks_and_crowding_match_brute_force(n_obj, seed):
    for f in random_sets(n_obj, seed):
        expected_rank = brute_ranks(f)
        methods = ["sort", "matrix"] if n_obj == 2 else ["matrix"]
        for method in methods:
            rank = np.asarray(rank_jit(jnp.asarray(f, jnp.float32), method=method))
            np.testing.assert_array_equal(rank, expected_rank, err_msg=f"{method}\n{f}")
        crowding = np.asarray(crowding_jit(jnp.asarray(f, jnp.float32), rank))
        expected = brute_crowding(f.astype(np.float32), expected_rank)
        np.testing.assert_allclose(crowding, expected, rtol=1e-5, atol=1e-6)
        assert not np.any(np.isnan(crowding))


def numpy_dominance(f, active):
    """(N, N) bool, [i, j]: active row i dominates active row j (dense numpy broadcasting)."""
    no_worse = np.all(f[:, None, :] <= f[None, :, :], axis=-1)
    better = np.any(f[:, None, :] < f[None, :, :], axis=-1)
    return no_worse & better & active[:, None] & active[None, :]


def numpy_peeled_ranks(f, n_stop):
    """Fronts peeled from the dense matrix until n_stop rows are ranked; the rest (and the
    NaN rows after them) as `nondominated_rank` places them."""
    valid = np.all(np.isfinite(f), axis=1)
    dominates = numpy_dominance(np.where(valid[:, None], f, 0.0), valid)
    rank = np.full(len(f), -1)
    remaining, front = valid.copy(), 0
    while remaining.any() and np.sum(rank >= 0) < n_stop:
        on_front = remaining & ~np.any(dominates & remaining[:, None], axis=0)
        rank[on_front], remaining, front = front, remaining & ~on_front, front + 1
    leftover = valid & (rank < 0)
    rank[leftover] = front
    rank[~valid] = front + leftover.any()
    return rank


@pytest.mark.parametrize(("n_obj", "n"), [(3, 257), (2, 33), (4, 1)])
def test_packed_dominance_sort_equals_the_dense_matrix(n_obj, n):
    # Sizes off the 32-row words, coarse values (ties and duplicates), NaN rows, inactive rows
    # and early stops: the packed matrix and its peel against numpy's dense (N, N) matrix.
    rng = np.random.default_rng(10 + n_obj)
    packed_jit = jax.jit(_sorting.packed_dominance)
    f = np.round(rng.random((n, n_obj)), 1)
    f[rng.integers(0, n, n // 5)] = f[0]  # duplicates of row 0
    f[rng.integers(0, n, n // 10), rng.integers(0, n_obj)] = np.nan
    active = rng.random(n) < 0.9
    clean = np.nan_to_num(f)
    words = np.asarray(packed_jit(jnp.asarray(clean, jnp.float32), jnp.asarray(active)))
    bits = (words[:, None, :] >> np.arange(32, dtype=np.uint32)[None, :, None]) & 1
    unpacked = bits.reshape(-1, n)[:n].astype(bool)
    np.testing.assert_array_equal(unpacked, numpy_dominance(clean, active))
    assert not np.any(bits.reshape(-1, n)[n:]), "padding rows dominate nothing"
    for n_stop in (None, n // 2):
        rank = rank_jit(jnp.asarray(f, jnp.float32), active=jnp.asarray(active),
                        method="matrix", n_stop=n_stop)
        inactive_as_nan = np.where(active[:, None], f, np.nan).astype(np.float32)
        expected = numpy_peeled_ranks(inactive_as_nan, n if n_stop is None else n_stop)
        np.testing.assert_array_equal(np.asarray(rank), expected, err_msg=f"{n=} {n_stop=}")


def test_constrained_rank_matches_constrained_domination():
    rng = np.random.default_rng(3)
    f = rng.integers(0, 5, (60, 2)).astype(float)
    cv = np.where(rng.random(60) < 0.5, 0.0, rng.integers(1, 6, 60).astype(float))
    excluded = np.zeros(60, bool)
    excluded[[2, 9]] = True
    f[4, 0] = np.nan
    invalid = excluded | np.isnan(f).any(axis=1)
    expected = brute_ranks(f, cv, invalid)
    rank = jax.jit(nsga2.constrained_rank)(jnp.asarray(f), jnp.asarray(cv), jnp.asarray(excluded))
    np.testing.assert_array_equal(np.asarray(rank), expected)


def test_early_stop_keeps_the_first_fronts():
    f = np.random.default_rng(4).random((200, 2))
    full = np.asarray(rank_jit(jnp.asarray(f)))
    stopped = np.asarray(rank_jit(jnp.asarray(f), n_stop=50))
    k = stopped.max()  # the rows left unranked share front k
    assert np.sum(full < k) >= 50
    np.testing.assert_array_equal(stopped[full < k], full[full < k])
    assert np.all(stopped[full >= k] == k)


def test_hypervolume_2d_matches_inclusion_exclusion():
    rng = np.random.default_rng(5)
    ref = np.array([1.1, 1.2])
    hv_jit = jax.jit(nsga2.hypervolume_2d)
    for _ in range(20):
        n = rng.integers(1, 9)
        points = rng.random((n, 2)) * 1.3  # some outside the reference box
        if n > 2:
            points[1] = points[0]  # a duplicate
        expected = brute_hypervolume(points, ref)
        # Padded to 8 rows with masked-out garbage, so one compilation serves every n.
        padded = np.concatenate([points, rng.random((8 - n, 2)) * 0.1])
        mask = np.arange(8) < n
        hv = float(hv_jit(jnp.asarray(padded), jnp.asarray(ref), jnp.asarray(mask)))
        assert hv == pytest.approx(expected, rel=1e-5, abs=1e-7)
    # NaN rows and masked rows add nothing (without a mask, and with one).
    points = np.array([[0.2, 0.5], [np.nan, 0.1], [0.5, 0.2]])
    hv = jax.jit(nsga2.hypervolume_2d)(jnp.asarray(points), jnp.asarray(ref))
    assert float(hv) == pytest.approx(brute_hypervolume(points[[0, 2]], ref), rel=1e-6)
    padded = np.concatenate([points, np.zeros((5, 2))])
    masked = hv_jit(jnp.asarray(padded), jnp.asarray(ref), jnp.arange(8) < 2)
    assert float(masked) == pytest.approx(brute_hypervolume(points[[0]], ref), rel=1e-6)



@pytest.mark.parametrize("n_obj", [2, 3, 4])
def test_hypervolume_of_any_dimension_matches_inclusion_exclusion(n_obj):
    rng = np.random.default_rng(n_obj)
    ref = np.linspace(1.1, 1.3, n_obj)
    for _ in range(15):
        n = rng.integers(1, 9)
        points = np.round(rng.random((n, n_obj)) * 1.3, 1)  # ties, some outside the box
        if n > 2:
            points[1] = points[0]  # a duplicate
        assert nsga2.hypervolume(points, ref) == pytest.approx(
            brute_hypervolume(points, ref), rel=1e-12, abs=1e-14)
    with_nan = np.concatenate([points, np.full((1, n_obj), np.nan)])
    assert nsga2.hypervolume(with_nan, ref) == nsga2.hypervolume(points, ref)
    assert nsga2.hypervolume(np.zeros((0, n_obj)), ref) == 0.0


def test_hypervolume_rejects_bad_shapes_naming_the_argument():
    with pytest.raises(InputError, match="^f must be an \\(n, m\\) array"):
        nsga2.hypervolume(np.zeros(3), [1.0, 1.0, 1.0])
    with pytest.raises(InputError, match="^ref_point must be 3 finite numbers"):
        nsga2.hypervolume(np.zeros((4, 3)), [1.0, 1.0])
    with pytest.raises(InputError, match="^ref_point"):
        nsga2.hypervolume(np.zeros((4, 2)), [1.0, np.inf])

def test_hypervolume_of_the_analytic_zdt_fronts():
    # Published values of the continuous fronts at (1.1, 1.1).
    ref = jnp.array([1.1, 1.1])
    hv_jit = jax.jit(nsga2.hypervolume_2d)  # compiled, not op by op
    for front, value in [
        (problems.zdt1_front(20_000), 0.8767),
        (problems.zdt2_front(20_000), 0.5433),
        (problems.zdt3_front(200_000), 1.3318),
    ]:
        assert float(hv_jit(jnp.asarray(front), ref)) == pytest.approx(value, abs=2e-4)


def test_spread_of_even_and_clustered_fronts():
    spread = jax.jit(nsga2.spread)  # one compilation (11 rows), not op by op
    even = np.stack([np.linspace(0, 1, 11), np.linspace(1, 0, 11)], axis=1)
    assert float(spread(jnp.asarray(even), jnp.ones(11, bool))) == pytest.approx(0, abs=1e-6)
    gaps = np.array([0.1, 0.1, 0.5, 0.1])
    t = np.concatenate([[0.0], np.cumsum(gaps)])
    clustered = np.stack([t, -t], axis=1) * np.sqrt(0.5)
    d = gaps
    expected = np.sum(np.abs(d - d.mean())) / (len(d) * d.mean())
    # The 5 points among 6 rows off the front, in between them in the (f1, f2) order.
    rows = np.concatenate([clustered, clustered + 0.01, clustered[:1] + 0.02])
    value = float(spread(jnp.asarray(rows), jnp.arange(11) < 5))
    assert value == pytest.approx(expected, rel=1e-5)


def test_spread_of_three_objectives_is_from_nearest_neighbours():
    # Deb's spread with nearest-neighbour gaps, against numpy's (n, n) distances; rows off the
    # mask, a NaN row and a duplicate (gap 0) included.
    rng = np.random.default_rng(12)
    f = rng.random((50, 3))
    f[7] = f[3]
    f[9, 1] = np.nan
    mask = rng.random(50) < 0.8
    members = f[mask & np.all(np.isfinite(f), axis=1)]
    distance = np.linalg.norm(members[:, None] - members[None, :], axis=-1)
    np.fill_diagonal(distance, np.inf)
    gaps = distance.min(axis=1)
    expected = np.sum(np.abs(gaps - gaps.mean())) / (len(gaps) * gaps.mean())
    value = jax.jit(nsga2.spread)(jnp.asarray(f), jnp.asarray(mask))
    assert float(value) == pytest.approx(expected, rel=1e-5)


def test_duplicate_rows_keep_first_occurrence():
    rng = np.random.default_rng(6)
    x = rng.random((30, 5)).astype(np.float32)
    x[[7, 12, 29]] = x[3]
    x[20] = x[15]
    expected = np.zeros(30, bool)
    expected[[7, 12, 29, 20]] = True
    np.testing.assert_array_equal(np.asarray(jax.jit(nsga2.duplicate_rows)(jnp.asarray(x))),
                                  expected)


def test_controlled_elitism_caps_the_first_front():
    # 200 rows: 120 on front 0, 50 on front 1, 30 on front 2; keep 100 with p = 0.35.
    rank = np.repeat([0, 1, 2], [120, 50, 30])
    crowding = np.random.default_rng(7).random(200)
    survivors = jax.jit(nsga2.survivors, static_argnums=(2, 3))  # compiled, not op by op
    keep = np.asarray(survivors(jnp.asarray(rank), jnp.asarray(crowding), 100, 0.35))
    assert len(set(keep)) == 100
    assert np.sum(rank[keep] == 0) == 35  # quota floor(0.35 * 100)
    plain = np.asarray(survivors(jnp.asarray(rank), jnp.asarray(crowding), 100, None))
    assert np.all(rank[plain] == 0)
    # Within the first front, the most isolated rows are the ones kept.
    kept_front = keep[rank[keep] == 0]
    assert np.min(crowding[kept_front]) >= np.sort(crowding[:120])[-35]


def test_tournament_prefers_dominance_then_crowding():
    # Row 3 is dominated by every other row (and has the largest crowding): it can never win.
    f = jnp.array([[0.0, 1.0], [1.0, 0.0], [0.5, 0.5], [2.0, 2.0]])
    crowding = jnp.array([1.0, 5.0, 2.0, 9.0])
    winners = np.asarray(
        jax.jit(nsga2.binary_tournament)(jax.random.key(0), f, jnp.zeros(4), crowding)
    )
    # Every individual enters two tournaments.
    assert winners.shape == (4,)
    assert 3 not in winners


# ---------------------------------------------------------------------------------------------
# Whole runs
# ---------------------------------------------------------------------------------------------

ZDT_LOWER, ZDT_UPPER = problems.zdt_bounds(30)


def test_mixed_mutation_is_a_quarter_gaussian_at_twice_the_population_spread():
    """The default mutation's operator choice and step (`_breed` without crossover, every
    variable mutated, 4,000 offspring): variable 0 is 0.5 in every parent (spread 0), so only
    PM moves it and the unmoved children are the Gaussian quarter; variable 1 is +-1 (spread
    1), so a Gaussian child c has E[c^2] = 1 + (2 * 1)^2 = 5 whichever parent it came from (the
    one-fifth step of 0.1 of the range 200 would give ~401), while PM's range-scaled steps give
    far more."""
    from qcm_jax.nsga2 import _algorithm as algorithm
    from qcm_jax.nsga2._variation import gaussian_noise

    pop = 4_000
    lower = jnp.array([0.0, -100.0], jnp.float32)
    upper = jnp.array([1.0, 100.0], jnp.float32)
    parents = np.stack([np.full(pop, 0.5), np.where(np.arange(pop) % 2, 1.0, -1.0)], axis=1)
    state = algorithm._blank_state(jax.random.key_data(jax.random.key(0)), lower, upper,
                                   [1.0, 1.0], pop, 2, 0.1)
    state = state._replace(x=jnp.asarray(parents, jnp.float32), f=jnp.zeros((pop, 2)))
    options = nsga2.Options(crossover_prob=0.0, mutation_prob=1.0, mutation_individual_prob=1.0)
    n_bits = sum(algorithm._breeding_bit_sizes(pop, 2))
    bits = jax.random.bits(jax.random.key(1), (n_bits,), jnp.uint32)
    noise = gaussian_noise(jax.random.key(2), (pop, 2))
    breed = jax.jit(algorithm._breed, static_argnames="options")  # one compile, not many ops
    children, _, _ = breed(state, bits, noise, jax.random.key(3), options)
    children = np.asarray(children, np.float64)
    gaussian = children[:, 0] == 0.5
    assert np.mean(gaussian) == pytest.approx(0.25, abs=0.03)  # binomial sd 0.007
    assert np.mean(children[gaussian, 1] ** 2) == pytest.approx(5.0, abs=1.0)  # sd ~0.22
    assert np.mean(children[~gaussian, 1] ** 2) > 50.0


@pytest.mark.parametrize(
    "objective, threshold",
    [(problems.zdt1, 0.86),  # in CI; ZDT2-3 slow (each a compile; the suite covers them)
     pytest.param(problems.zdt2, 0.52, marks=pytest.mark.slow),
     pytest.param(problems.zdt3, 1.30, marks=pytest.mark.slow)],
    ids=["zdt1", "zdt2", "zdt3"],
)
def test_zdt_hypervolume(objective, threshold):
    result = nsga2.minimize(
        objective, ZDT_LOWER, ZDT_UPPER, pop_size=100, n_generations=200, ref_point=[1.1, 1.1]
    )
    hv = float(nsga2.hypervolume_2d(jnp.asarray(result.f), jnp.array([1.1, 1.1])))
    assert hv >= threshold
    assert result.history.hypervolume[-1] == pytest.approx(hv, rel=1e-5)
    assert np.all(np.diff(result.f[:, 0]) > 0)  # sorted, no duplicates
    assert len(np.unique(result.x, axis=0)) == len(result.x)
    assert result.history.hypervolume.shape == (200,)


@pytest.mark.slow
def test_zdt1_polynomial_mutation_matches_pymoo_level():
    result = nsga2.minimize(
        problems.zdt1, ZDT_LOWER, ZDT_UPPER, n_generations=200, ref_point=[1.1, 1.1],
        mutation="polynomial",
    )
    assert result.history.hypervolume[-1] >= 0.86


def test_srn_lands_on_its_front():
    reference = problems.srn_front(1000)
    result = nsga2.minimize(
        problems.srn, problems.SRN_LOWER, problems.SRN_UPPER, constraints=problems.srn_constraints,
        pop_size=100, n_generations=150, seed=1,
    )
    g = np.asarray(problems.srn_constraints(jnp.asarray(result.x)))
    assert np.all(g <= 1e-4)
    assert np.all(result.violation == 0)
    scale = reference.max(axis=0) - reference.min(axis=0)
    distance = np.min(
        np.linalg.norm((result.f[:, None, :] - reference[None]) / scale, axis=-1), axis=1
    )
    # The worst point is the front's end on the circle, not quite converged at 150 generations:
    # over seeds 0-5 it lies 0.0058-0.0094 of the span off for pymoo 0.6.2 itself and
    # 0.0068-0.0117 (seed 1, this run) for the default mutation, 0.0061-0.0099 for PM.
    assert np.max(distance) < 0.015
    ref = reference.max(axis=0) + 0.1 * scale
    hv = float(nsga2.hypervolume_2d(jnp.asarray(result.f), jnp.asarray(ref)))
    hv_ref = float(nsga2.hypervolume_2d(jnp.asarray(reference), jnp.asarray(ref)))
    assert hv >= 0.98 * hv_ref


def test_controlled_elitism_run():
    result = nsga2.minimize(
        problems.zdt1, ZDT_LOWER, ZDT_UPPER, pop_size=40, n_generations=100,
        ref_point=[1.1, 1.1], pareto_fraction=0.35,
    )
    rank = np.asarray(result.state.rank)
    assert np.sum(rank == 0) == int(0.35 * 40)  # the first front holds its quota, no more
    assert rank.max() >= 2
    assert result.history.hypervolume[-1] > 0.5


def test_nan_objectives_count_as_worst():
    def partly_nan(x):
        f = problems.zdt1(x)
        return jnp.where((x[:, :1] > 0.8), jnp.nan, f)

    result = nsga2.minimize(
        partly_nan, ZDT_LOWER, ZDT_UPPER, pop_size=40, n_generations=40, ref_point=[1.1, 1.1]
    )
    assert np.all(np.isfinite(result.f)) and len(result.f) > 0
    assert np.all(result.x[:, 0] <= 0.8)
    assert np.all(np.isfinite(result.history.hypervolume))


@pytest.mark.skipif(not jax.config.jax_enable_x64, reason="needs jax_enable_x64")
def test_float64_run():
    result = nsga2.minimize(
        problems.zdt1, ZDT_LOWER, ZDT_UPPER, pop_size=20, n_generations=10, seed=2,
        dtype=jnp.float64,
    )
    assert result.state.x.dtype == jnp.float64 and result.f.dtype == np.float64
    assert result.state.key.dtype == jnp.uint32


def test_float32_stays_float32():
    result = nsga2.minimize(problems.zdt1, ZDT_LOWER, ZDT_UPPER, seed=1, **SMALL)
    for name in ("x", "f", "violation", "crowding", "sigma", "hypervolume", "spread"):
        assert getattr(result.state, name).dtype == jnp.float32, name


# ---------------------------------------------------------------------------------------------
# Determinism, resume, compilation
# ---------------------------------------------------------------------------------------------

SMALL = dict(pop_size=20, n_generations=30, ref_point=[1.1, 1.1])


def assert_results_equal(a, b):
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.f, b.f)
    for name in nsga2.State._fields:
        np.testing.assert_array_equal(getattr(a.state, name), getattr(b.state, name))


def test_same_seed_is_bit_identical_and_seeds_differ():
    a = nsga2.minimize(problems.zdt1, ZDT_LOWER, ZDT_UPPER, seed=3, **SMALL)
    b = nsga2.minimize(problems.zdt1, ZDT_LOWER, ZDT_UPPER, seed=3, **SMALL)
    assert_results_equal(a, b)
    for field_a, field_b in zip(a.history, b.history):
        np.testing.assert_array_equal(field_a, field_b)
    c = nsga2.minimize(problems.zdt1, ZDT_LOWER, ZDT_UPPER, seed=4, **SMALL)
    assert not np.array_equal(a.state.x, c.state.x)


def _save_and_stop_at(path, stop_generation):
    """A callback that writes the state to ``path`` (npz) at ``stop_generation`` and stops."""

    def save_and_stop(generation, state):
        if generation == stop_generation:
            np.savez(path, **nsga2.state_to_arrays(state))
            return True
        return False

    return save_and_stop


def test_resume_from_npz_checkpoint_equals_uninterrupted_run(tmp_path):
    full = nsga2.minimize(problems.zdt1, ZDT_LOWER, ZDT_UPPER, seed=5, **SMALL)
    path = tmp_path / "checkpoint.npz"
    save_and_stop = _save_and_stop_at(path, 12)

    first = nsga2.minimize(
        problems.zdt1, ZDT_LOWER, ZDT_UPPER, seed=5, callback=save_and_stop, **SMALL
    )
    assert len(first.history.generation) == 12
    with np.load(path) as arrays:
        saved = nsga2.state_from_arrays(arrays)
    assert int(saved.generation) == 12
    resumed = nsga2.minimize(problems.zdt1, ZDT_LOWER, ZDT_UPPER, seed=5, state=saved, **SMALL)
    assert_results_equal(full, resumed)
    np.testing.assert_array_equal(resumed.history.generation, np.arange(13, 31))
    for name in ("hypervolume", "n_fronts", "spread"):
        np.testing.assert_array_equal(
            getattr(resumed.history, name), getattr(full.history, name)[12:]
        )


@pytest.mark.parametrize("mutation", [m if m == nsga2.DEFAULT_MUTATION else
                                      pytest.param(m, marks=pytest.mark.slow)
                                      for m in nsga2.MUTATIONS])  # the default in CI
def test_callback_and_chunking_never_change_the_numbers(mutation):
    # Before every generation ran in one compiled scan, a run driven per generation from
    # Python (with a callback) and a scanned run differed in the last bits for the Gaussian
    # mutations: XLA fused the step differently inside the loop.
    kw = dict(SMALL, mutation=mutation, n_generations=37)  # 38 steps: chunks 16 + 16 + 6
    plain = nsga2.minimize(problems.zdt1, ZDT_LOWER, ZDT_UPPER, seed=2, **kw)
    seen = []
    watched = nsga2.minimize(problems.zdt1, ZDT_LOWER, ZDT_UPPER, seed=2,
                             callback=lambda g, s: seen.append(g), **kw)
    assert seen == list(range(1, 38))
    assert_results_equal(plain, watched)
    for a, b in zip(plain.history, watched.history):
        np.testing.assert_array_equal(a, b)


def test_callback_stop_returns_that_generation():
    kw = dict(SMALL, n_generations=40)
    stopped = nsga2.minimize(problems.zdt1, ZDT_LOWER, ZDT_UPPER, seed=6,
                             callback=lambda g, s: g == 21, **kw)
    assert int(stopped.state.generation) == 21
    np.testing.assert_array_equal(stopped.history.generation, np.arange(1, 22))
    shorter = nsga2.minimize(problems.zdt1, ZDT_LOWER, ZDT_UPPER, seed=6,
                             **dict(kw, n_generations=21))
    assert_results_equal(stopped, shorter)


def test_second_call_does_not_recompile():
    nsga2.minimize(problems.zdt1, ZDT_LOWER, ZDT_UPPER, seed=0, **SMALL)
    size = _run_chunk._cache_size()
    nsga2.minimize(problems.zdt1, ZDT_LOWER, ZDT_UPPER, seed=1, **SMALL)
    assert _run_chunk._cache_size() == size


def test_low_level_init_step_equal_minimize():
    options = nsga2.Options(mutation=nsga2.DEFAULT_MUTATION)
    state = nsga2.init(
        jax.random.key(3), problems.zdt1, ZDT_LOWER, ZDT_UPPER, pop_size=20,
        ref_point=[1.1, 1.1], options=options,
    )
    for _ in range(30):
        state = nsga2.step(state, problems.zdt1, options=options)
    reference = nsga2.minimize(problems.zdt1, ZDT_LOWER, ZDT_UPPER, seed=3, **SMALL)
    np.testing.assert_array_equal(state.x, reference.state.x)


# ---------------------------------------------------------------------------------------------
# Bad input
# ---------------------------------------------------------------------------------------------


def wrong_rows(x):
    return jnp.zeros((x.shape[0] + 1, 2))


def one_dimensional(x):
    return x[:, 0]


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(lower=np.ones(3), upper=np.ones(3)), "lower"),
        (dict(lower=np.zeros(3), upper=np.ones(4)), "upper"),
        (dict(lower=np.zeros((3, 1)), upper=np.ones((3, 1))), "lower"),
        (dict(pop_size=3), "pop_size"),
        (dict(pop_size=7), "pop_size"),
        (dict(pop_size=10.5), "pop_size"),
        (dict(n_generations=0), "n_generations"),
        (dict(seed=-1), "seed"),
        (dict(objective=wrong_rows), "objective"),
        (dict(objective=one_dimensional), "objective"),
        (dict(constraints=one_dimensional), "constraints"),
        (dict(ref_point=[1.0, 2.0, 3.0]), "ref_point"),
        (dict(mutation="cauchy"), "mutation"),
        (dict(pareto_fraction=1.5), "pareto_fraction"),
        (dict(callback="print"), "callback"),
        (dict(dtype=np.int32), "dtype"),
        (dict(refill_duplicates="yes"), "refill_duplicates"),
        (dict(refill_duplicates=True, eliminate_duplicates=False), "refill_duplicates"),
        (dict(infeasible_reserve=1.0), "infeasible_reserve"),
        (dict(snap_extremes="yes"), "snap_extremes"),
    ],
)
def test_bad_input_raises_value_error_naming_the_argument(kwargs, name):
    arguments = dict(objective=problems.zdt1, lower=np.zeros(3), upper=np.ones(3))
    arguments.update(kwargs)
    objective = arguments.pop("objective")
    lower = arguments.pop("lower")
    upper = arguments.pop("upper")
    with pytest.raises(ValueError, match=name):
        nsga2.minimize(objective, lower, upper, n_generations=arguments.pop("n_generations", 2),
                       **arguments)


def test_state_of_another_shape_is_rejected():
    result = nsga2.minimize(problems.zdt1, ZDT_LOWER, ZDT_UPPER, seed=0, **SMALL)
    with pytest.raises(ValueError, match="state"):
        nsga2.minimize(problems.zdt1, ZDT_LOWER, ZDT_UPPER, pop_size=40, state=result.state)
    with pytest.raises(ValueError, match="n_generations"):
        nsga2.minimize(
            problems.zdt1, ZDT_LOWER, ZDT_UPPER, pop_size=20, n_generations=10,
            state=result.state,
        )
    with pytest.raises(ValueError, match="arrays"):
        nsga2.state_from_arrays({"x": np.zeros(3)})


# ---------------------------------------------------------------------------------------------
# Building blocks tuned for XLA:CPU: they must give exactly what they replace
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, pytest.param(1, marks=pytest.mark.slow),
                                  pytest.param(12345, marks=pytest.mark.slow), 2**31 + 7])
def test_unrolled_threefry_is_jax_threefry(seed):
    from qcm_jax.nsga2._random import THREEFRY_UNROLLED

    data = jax.random.key_data(jax.random.key(seed))
    ref = jax.random.wrap_key_data(data)
    ours = jax.random.wrap_key_data(data, impl=THREEFRY_UNROLLED)
    same = np.testing.assert_array_equal
    same(jax.random.bits(ours, (7, 13)), jax.random.bits(ref, (7, 13)))
    same(jax.random.bits(ours, (5,), jnp.uint8), jax.random.bits(ref, (5,), jnp.uint8))
    same(jax.random.key_data(jax.random.split(ours, 4)),
         jax.random.key_data(jax.random.split(ref, 4)))
    same(jax.random.key_data(jax.random.fold_in(ours, 17)),
         jax.random.key_data(jax.random.fold_in(ref, 17)))
    same(jax.random.normal(ours, (101,)), jax.random.normal(ref, (101,)))
    same(jax.random.uniform(ours, (3, 5)), jax.random.uniform(ref, (3, 5)))
    same(jax.random.permutation(ours, 50), jax.random.permutation(ref, 50))
    same(jax.random.key_data(jax.random.key(seed, impl=THREEFRY_UNROLLED)), data)


@pytest.mark.parametrize("n", [pytest.param(1, marks=pytest.mark.slow),
                               pytest.param(2, marks=pytest.mark.slow), 7,
                               pytest.param(200, marks=pytest.mark.slow), 1500,
                               pytest.param(65536, marks=pytest.mark.slow), 65537])
def test_lexsort_equals_jnp_lexsort_with_ties_nan_and_signed_zeros(n):
    # (CI runs the sizes that take each path: 7 and 1500 radix passes with a partial last
    # vector, 65,537 the multi-array sort above RADIX_MAX; the other sizes are marked slow.)
    """Radix passes up to RADIX_MAX (65,536) items, one multi-array sort above."""
    from qcm_jax.nsga2._order import lexsort as lexsort_eager

    lexsort = jax.jit(lexsort_eager, static_argnames=("axis", "bits"))  # one compile per set

    rng = np.random.default_rng(n)
    values = [-np.inf, -1.5, -0.0, 0.0, 0.25, 2.0, np.inf, np.nan]
    a = rng.choice(values, size=n).astype(np.float32)
    b = rng.integers(0, 4, size=n).astype(np.int32)
    c = rng.normal(size=n).astype(np.float32)
    c[::3] = c[0]
    signed = rng.integers(-(2**31), 2**31, size=n).astype(np.int32)
    signed[::4] = -7
    unsigned = signed.view(np.uint32)
    flags = rng.random(n) < 0.5
    sets = [(c, a, b), (unsigned, flags)]
    if n in (7, 200):
        sets += [(a,), (signed,), (c, b), (a, c), (flags, c)]
    for keys in sets:
        np.testing.assert_array_equal(lexsort(keys), jnp.lexsort(keys))
    # Integer keys declared to fit in fewer bits (front indices in [0, N], 2-bit levels),
    # their digits shared with the neighbouring keys' bits.
    front = rng.integers(0, n + 1, size=n).astype(np.int32)
    front_bits = n.bit_length()
    for keys, bits in [((c, front), (None, front_bits)),
                       ((unsigned, -c, front), (None, None, front_bits)),
                       ((b, front, flags), (2, front_bits, None))]:
        np.testing.assert_array_equal(lexsort(keys, bits=bits), jnp.lexsort(keys))
    if jax.config.jax_enable_x64:
        wide = rng.choice(values, size=n)
        np.testing.assert_array_equal(lexsort((wide, b)), jnp.lexsort((wide, b)))
    rows = np.stack([a, c])
    np.testing.assert_array_equal(lexsort((rows, np.stack([b, b])), axis=1),
                                  jnp.lexsort((rows, np.stack([b, b])), axis=1))
    fronts = np.stack([front, front[::-1]])
    np.testing.assert_array_equal(lexsort((rows, fronts), axis=1, bits=(None, front_bits)),
                                  jnp.lexsort((rows, fronts), axis=1))


def test_subset_order_of_the_pair_order_is_the_subsets_lexsort():
    # The survivors' (f1, f2) order, taken from their parents' and offspring's sort, against
    # jnp.lexsort of the survivors alone: ties, NaN rows and signed zeros, rows in any order.
    from qcm_jax.nsga2._order import pair_order, subset_order

    rng = np.random.default_rng(5)
    values = np.array([-np.inf, -1.5, -0.0, 0.0, 0.25, 2.0, np.inf, np.nan], np.float32)
    f = rng.choice(values, size=(200, 2))
    f[::7] = f[0]  # runs of equal rows
    rows = rng.permutation(200)[:100]
    got = jax.jit(lambda f, rows: subset_order(pair_order(f), rows))(f, rows)
    np.testing.assert_array_equal(got, jnp.lexsort((f[rows, 1], f[rows, 0])))


@pytest.mark.parametrize("n", [2, 100, 1024, 1025, 5000])
def test_argsort_bits_is_a_stable_argsort_of_the_top_bits(n):
    from qcm_jax.nsga2._order import PACKED_MAX, argsort_bits

    keys = jax.random.bits(jax.random.key(n), (2, n), jnp.uint32)
    keys = keys.at[:, ::5].set(keys[:, :1])  # ties
    got = np.asarray(argsort_bits(keys))
    shift = max(1, (n - 1).bit_length()) if n <= PACKED_MAX else 0
    for row, order in zip(np.asarray(keys), got):
        np.testing.assert_array_equal(order, np.argsort(row >> shift, kind="stable"))


def test_seeds_past_32_bits_are_refused_not_wrapped():
    # JAX keeps a seed's low 32 bits (key(2**32) == key(0)): minimize says so instead of
    # silently rerunning seed 0; below 2**32 the key is JAX's own, made on the host.
    from qcm_jax.nsga2._minimize import _seed_key

    lower, upper = np.zeros(2), np.ones(2)
    with pytest.raises(ValueError, match=r"seed must be < 2\*\*32"):
        nsga2.minimize(lambda x: x, lower, upper, pop_size=8, n_generations=1, seed=2**32)
    for seed in (0, 7, 2**31, 2**32 - 1):
        want = np.asarray(jax.random.key_data(jax.random.key(seed)))
        np.testing.assert_array_equal(_seed_key(seed), want)
        assert _seed_key(seed).dtype == want.dtype


# ---------------------------------------------------------------------------------------------
# Constrained problems under the default: a reserved infeasible share and bound snapping from
# the first front's extremes (benchmarks/README.md, "OSY: a reserved infeasible share ...")
# ---------------------------------------------------------------------------------------------


def test_reserve_keeps_the_best_infeasible_rows_and_plain_survivors_otherwise():
    from qcm_jax.nsga2._algorithm import _rank_and_crowd, _reserve_infeasible

    rng = np.random.default_rng(0)
    f = np.concatenate([rng.random((8, 2)),  # feasible rows 0-7
                        [[0.0, 0.0], [10.0, 10.0], [11.0, 11.0], [5.0, 5.0]]]).astype(np.float32)
    # Infeasible rows 8-11: in (f, violation) rows 8, 9 and 11 are non-dominated (row 10 is
    # dominated by 9); 8 and 9 are that front's extremes (+inf crowding), 11 is interior.
    # By violation alone (plain survival) 9, 10 would come first, then 11, then 8.
    violation = np.array([0.0] * 8 + [5.0, 0.1, 0.2, 3.0], np.float32)
    excluded = np.zeros(12, bool)
    eligible = ~excluded
    tie_bits = rng.integers(0, 2**32, 12, dtype=np.uint32)

    @jax.jit
    def run(f, violation):
        rank, crowding = _rank_and_crowd(f, violation, excluded, 6, True)
        plain = nsga2.survivors(rank, crowding, 12, None, eligible, tie_bits, max_rank=12)
        keep = _reserve_infeasible(plain[:6], f, violation, rank, crowding, eligible,
                                   tie_bits, 2)
        return rank, plain, keep

    rank, plain, keep = (np.asarray(a) for a in run(f, violation))
    expected = {8, 9} | set([i for i in plain if i not in (8, 9)][:4])
    assert set(keep.tolist()) == expected
    assert 8 in keep and 10 not in keep and 11 not in keep  # not the by-violation choice
    assert np.all(np.diff(rank[keep]) >= 0)  # survivors in rank order, as plain survival's
    # Without infeasible rows the reserve changes nothing.
    rank, plain, keep = (np.asarray(a) for a in run(f, np.zeros(12, np.float32)))
    np.testing.assert_array_equal(keep, plain[:6])


OSY = problems.SUITE["osy"]


def osy_run(seed, **kw):
    return nsga2.minimize(OSY.objective, OSY.lower, OSY.upper, pop_size=100,
                          n_generations=OSY.n_generations, seed=seed,
                          constraints=OSY.constraints, **kw)


@pytest.mark.parametrize("seed, old_min_f1, reserve", [(59, -240.58, None), (129, -147.98, 0.1)])
def test_default_reaches_the_end_of_the_osy_front(seed, old_min_f1, reserve, x64_off):
    # Seed 59's front stopped at the CD/BC junction without the snapping (the default's), seed
    # 129's had nothing beyond x1 = 0 without the infeasible reserve (an option) (HV 0.94 and
    # 0.54 of pymoo's mean); OSY's front ends at f1 = -274 (x = (5, 1, 5, 0, 5, 0)). x64 off,
    # as the benchmark ran (x64 changes the random stream, so other seeds fail then).
    assert osy_run(seed, infeasible_reserve=reserve).f[:, 0].min() < -270.0
    old = osy_run(seed, infeasible_reserve=0.0, snap_extremes=False)
    assert old.f[:, 0].min() == pytest.approx(old_min_f1, abs=0.01)


@pytest.mark.parametrize("reserve", [None, 0.1])
def test_constrained_default_resumes_bit_identically(tmp_path, reserve):
    full = osy_run(7, infeasible_reserve=reserve)
    path = tmp_path / "checkpoint.npz"
    osy_run(7, callback=_save_and_stop_at(path, 40), infeasible_reserve=reserve)
    with np.load(path) as arrays:
        saved = nsga2.state_from_arrays(arrays)
    assert_results_equal(full, osy_run(7, state=saved, infeasible_reserve=reserve))
