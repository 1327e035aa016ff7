"""Suspension design problems solved with NSGA-II, and a gradient polish.

The paper's problem (eqs. 16–18): find x = (f_ns, ξ_s) in [1, 4] Hz × [0.1, 0.9] minimizing
(RMS z̈_s, RMS F_dyn) on one road. A :class:`DesignProblem` generalizes each part of it:

* the design variables and their boxes (:class:`qcm_jax.design.DesignSpace`: f_ns, ξ_s, k_s,
  b_s and the vehicle's masses and tyre stiffness);
* two or three objectives and any constraints, each a metric of :data:`METRICS`
  (``travel_max <= 0.08`` is a rattle-space limit);
* load cases (:mod:`qcm_jax.cases`: masses, K and speeds) and road seeds, over which each
  metric is reduced to one number by the mean, a quantile or the worst case.

The objective is the simulator itself, traced into NSGA-II's compiled generation: each
(case, design) system's exact recurrence is computed once and every (design, case, road)
triple is one lane of the kernel (:func:`qcm_jax.kernel.lane_metrics` with ``system=``), one
kernel call per distinct speed; the roads are arguments, so one compiled objective serves any
seeds, masses and roughness, and its numbers are :func:`qcm_jax.simulate.simulate`'s bit for
bit. Designs with constraints are ranked feasibility-first.

Beyond the paper: each point of a two-objective front can take Pareto-descent steps (the
min-norm combination of the two gradients, Désidéri's MGDA, which decreases both objectives at
once); a step is kept only if the new design dominates the old one and stays feasible. JAX
differentiates the objective (``jax.jacfwd`` of :func:`make_objective`'s function works), but
the polish takes its gradients by central differences through the programs that simulate
anyway (:func:`_log_gradients` says why).
"""

from __future__ import annotations

import functools
import re
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from qcm_jax import cases as cases_lib
from qcm_jax import native, nsga2, programs
from qcm_jax.criteria import COMFORT_LIMIT, SAFE_MARGIN
from qcm_jax.design import PAPER_SPACE, DesignSpace, hardware, validate_space, vehicle_of
from qcm_jax.kernel import lane_metrics
from qcm_jax.simulate import (
    Scenario,
    check_dtype,
    n_inputs,
    road_buffer,
    settle_steps,
    step_bucket,
    validate_scenario,
)
from qcm_jax.spectral import harmonic_frequencies_hz, spectral_rms
from qcm_jax.types import METHODS, METRIC_NAMES, Metrics, Vehicle

__all__ = ["METRICS", "DesignProblem", "Front", "evaluate_points",
           "point_statistics", "make_objective", "objective_args", "optimize", "pareto_polish",
           "nondominated", "parse_constraint", "validate_problem", "problem_constraints",
           "nominal_vehicle"]

# Metrics an objective or a constraint may name (all minimized as objectives).
METRICS = METRIC_NAMES
SPECTRAL_METRICS = ("acc_rms", "fdyn_rms", "travel_rms")  # the others need a time history
OPERATORS = ("<=", ">=")


class DesignProblem(NamedTuple):
    """What is optimized (static: it selects the compiled objective; hashable).

    Attributes:
        scenario: the simulation settings (the nominal vehicle, road and speed).
        space: the design variables and the suspension values they leave fixed.
        objectives: 2 or 3 names from :data:`METRICS`, all minimized.
        constraints: ``((metric, "<=" | ">=", value), ...)``, feasible when it holds for the
            statistic of the metric (SI units, as the metric).
        cases: load cases ``((parameter, (v1, v2, ...)), ...)`` (:mod:`qcm_jax.cases`); ``()``
            is the scenario alone.
        n_seeds: number of roads (1 = the paper's single road).
        statistic: ``"mean"``, ``"quantile"`` or ``"max"`` over roads × cases.
        quantile: used when statistic is ``"quantile"``.
        constrained: also require acc < 0.315 m/s² and F_dyn < 25 % of the nominal F_stat
            (the paper's comfort and safety limits).
        method: ``"time"`` or ``"spectral"``.
        dtype: ``"float32"`` or ``"float64"``.
    """

    scenario: Scenario = Scenario()
    space: DesignSpace = PAPER_SPACE
    objectives: tuple = ("acc_rms", "fdyn_rms")
    constraints: tuple = ()
    cases: tuple = ()
    n_seeds: int = 1
    statistic: str = "mean"
    quantile: float = 0.9
    constrained: bool = False
    method: str = "time"
    dtype: str = "float32"


class Front(NamedTuple):
    """A set of designs with their objectives.

    Attributes:
        x: ``(n, d)`` design points (columns as the problem's variables).
        f: ``(n, m)`` the objectives' statistics (units of each metric).
    """

    x: np.ndarray
    f: np.ndarray


def parse_constraint(text: str) -> tuple[str, str, float]:
    """``"travel_max<=0.08"`` → ``("travel_max", "<=", 0.08)``; ``ValueError`` otherwise."""
    match = re.fullmatch(r"\s*([A-Za-z_]+)\s*(<=|>=)\s*(\S+)\s*", str(text))
    expected = (f"expected METRIC<=VALUE or METRIC>=VALUE with METRIC one of "
                f"{', '.join(METRICS)}")
    if not match or match.group(1) not in METRICS:
        raise ValueError(f"constraint = {text!r}: {expected}")
    try:
        value = float(match.group(3))
    except ValueError:
        raise ValueError(f"constraint = {text!r}: {expected}") from None
    if not np.isfinite(value):
        raise ValueError(f"constraint = {text!r}: the value must be a finite number")
    return match.group(1), match.group(2), value


def _nominal_case(problem: DesignProblem) -> dict:
    return cases_lib.case_grid(problem.cases)[0]


def nominal_vehicle(problem: DesignProblem, x=None):
    """The vehicle at which designs are reported: the scenario's with the nominal load case,
    and the design points' own vehicle variables when ``x (n, d)`` is given."""
    sc = cases_lib.case_scenario(problem.scenario, _nominal_case(problem))
    return sc.vehicle if x is None else vehicle_of(problem.space, x, sc.vehicle)


def problem_constraints(problem: DesignProblem) -> tuple:
    """Every constraint of the problem: ``constrained``'s two (comfort, safety at 25 % of the
    nominal F_stat, ``None`` standing for that per-design limit) and the explicit ones."""
    implied = (("acc_rms", "<=", COMFORT_LIMIT), ("fdyn_rms", "<=", None)) \
        if problem.constrained else ()
    return implied + tuple(problem.constraints)


def validate_problem(problem: DesignProblem) -> None:
    """``ValueError`` naming the setting for anything outside physical sense."""
    sc = problem.scenario
    validate_space(problem.space)
    objectives = tuple(problem.objectives)
    if not 2 <= len(objectives) <= 3:
        raise ValueError(f"objectives = {', '.join(objectives) or '(none)'}: give 2 or 3")
    allowed = SPECTRAL_METRICS if problem.method == "spectral" else METRICS
    for name in objectives:
        if name not in METRICS:
            raise ValueError(f"objective {name!r}: expected one of {', '.join(METRICS)}")
        if objectives.count(name) > 1:
            raise ValueError(f"objective {name}: given twice")
    for name in objectives + tuple(c[0] for c in problem.constraints):
        if name not in allowed:
            raise ValueError(f"{name} needs a time history: use method = time (the spectral "
                             f"method gives {', '.join(SPECTRAL_METRICS)})")
    for metric, op, value in problem.constraints:
        if metric not in METRICS or op not in OPERATORS or not np.isfinite(value):
            raise ValueError(f"constraint {metric}{op}{value}: expected METRIC<=VALUE or "
                             f"METRIC>=VALUE with METRIC one of {', '.join(METRICS)}")
    if problem.statistic not in cases_lib.STATISTICS:
        raise ValueError(f"statistic = {problem.statistic!r}: expected one of "
                         f"{', '.join(cases_lib.STATISTICS)}")
    if not 0 < problem.quantile < 1:
        raise ValueError(f"quantile = {problem.quantile:g}: must be in (0, 1)")
    if problem.method not in METHODS:
        raise ValueError(f"method = {problem.method!r}: expected {' or '.join(METHODS)}")
    cases_lib.validate_cases(problem.cases)
    if getattr(sc.road, "profile", None) is not None and any(c[0] == "road_k"
                                                             for c in problem.cases):
        raise ValueError("load road_k: a measured road (road file) has no K to vary")
    both = set(problem.space.names) & {c[0] for c in problem.cases}
    if both:
        name = sorted(both)[0]
        raise ValueError(f"{name} is both a design variable and a load case; it can be one")
    # Every corner of the box, in every case, must make a simulation the scenario allows
    # (the wheel hop's frequency is highest at a corner: stiff tyre, light wheel, stiff spring).
    space = problem.space
    d = len(space.names)
    corners = np.array([[space.variables[j][1 + (i >> j & 1)] for j in range(d)]
                        for i in range(2 ** d)])
    for case in cases_lib.case_grid(problem.cases):
        sc_case = cases_lib.case_scenario(sc, case)
        vehicles = vehicle_of(space, corners, sc_case.vehicle)
        k_s, _ = hardware(space, corners, nominal_vehicle(problem, corners).sprung_mass)
        for i in range(len(corners)):
            vehicle = sc_case.vehicle._replace(**{
                f: float(np.asarray(getattr(vehicles, f))[i]) for f in space.names
                if f in sc_case.vehicle._fields})
            validate_scenario(sc_case._replace(vehicle=vehicle), np.asarray(k_s)[i:i + 1])


class _Group(NamedTuple):
    """The load cases that share a speed: one kernel call (one road table) in the objective."""

    scenario: Scenario  # the group's nominal scenario (its speed)
    cases: tuple  # indices into the case grid
    k_of_case: tuple  # each case's index into ``ks``
    ks: tuple  # the group's distinct K values (None: the scenario's road as it is)


def _groups(problem: DesignProblem) -> tuple:
    grid = cases_lib.case_grid(problem.cases)
    out: dict = {}
    for i, case in enumerate(grid):
        sc = cases_lib.case_scenario(problem.scenario, case)
        out.setdefault(sc.speed, []).append((i, case.get("road_k")))
    groups = []
    for speed, members in out.items():
        ks = tuple(dict.fromkeys(k for _, k in members))
        sc = problem.scenario._replace(speed=speed)
        groups.append(_Group(sc, tuple(i for i, _ in members),
                             tuple(ks.index(k) for _, k in members), ks))
    return tuple(groups)


def _road_spec(problem: DesignProblem, k):
    road = problem.scenario.road
    return road if k is None else road._replace(k=float(k), iso_class=None)


class _Physics(NamedTuple):
    """The numbers of a problem that its compiled objective takes as data (so a new mass, tyre,
    time step or road roughness compiles nothing)."""

    vehicle: Vehicle  # the scenario's, each field a 0-d array (static_force None or an array)
    dt: jax.Array  # s
    n_settle: jax.Array  # int32, samples driven before the statistics start
    static: jax.Array | None  # (n_cases,) F_stat of each case's vehicle, N, None when m_s varies
    first_road_only: jax.Array  # bool: the statistics over each case's first road alone


def _physics(problem: DesignProblem, first_road_only: bool = False) -> _Physics:
    dtype = check_dtype(problem.dtype)
    sc = problem.scenario
    # numpy arrays: the objective's arguments, nothing computed (or compiled) here
    vehicle = Vehicle(*(None if f is None else np.asarray(f, dtype) for f in sc.vehicle))
    static = None
    if "sprung_mass" not in problem.space.names:  # each case's F_stat as simulate computes it
        static = np.asarray([cases_lib.case_scenario(sc, c).vehicle.static_load
                             for c in cases_lib.case_grid(problem.cases)], dtype)
    return _Physics(vehicle, np.asarray(sc.dt, dtype), np.asarray(settle_steps(sc), np.int32),
                    static, np.asarray(first_road_only))


def _structure(problem: DesignProblem) -> DesignProblem:
    """The problem with every number that travels as data (:class:`_Physics`, the roads) set
    to a placeholder: what the compiled objective depends on, its cache key."""
    sc = problem.scenario
    vehicle = Vehicle(0.0, 0.0, 0.0, 0.0, None if sc.vehicle.static_force is None else 0.0)
    road = sc.road._replace(k=0.0, iso_class=None, n0=0.0, waviness=0.0, profile=None)
    return problem._replace(scenario=sc._replace(vehicle=vehicle, road=road, dt=0.0,
                                                 settle_time=0.0))


def objective_args(problem: DesignProblem, seeds, *, first_road_only: bool = False):
    """The data argument of the objective: ``(per speed, physics)``.

    ``per speed`` has one entry per group of cases with one speed. Time method: each entry is
    that speed's road inputs ``(rows, T_buf)`` (zero-padded to simulate's buffer length) and
    T_in, the samples driven; rows K-major (``n_K · n_seeds``, at least 2: a
    single road is duplicated so that the kernel never sees a length-1 axis). Spectral: each
    entry is ``(freqs (H,), amps (n_K, H))``. ``physics`` holds the vehicle, ``dt``, the
    settling samples, each case's static load and ``first_road_only``: with it the
    statistics are those of each case's first road alone, the others simulated but not
    counted (how :func:`optimize` runs a one-road problem in the program of a problem with
    more roads; see its ``layout``).
    """
    dtype = check_dtype(problem.dtype)
    seeds = np.atleast_1d(np.asarray(seeds))
    data = []
    for group in _groups(problem):
        sc = group.scenario
        if problem.method == "spectral":
            per_k = [harmonic_frequencies_hz(sc._replace(road=_road_spec(problem, k)))
                     for k in group.ks]
            data.append((jnp.asarray(per_k[0][0], dtype),
                         jnp.asarray(np.stack([a for _, a in per_k]), dtype)))
            continue
        # Padded to the buffer length simulate's chunks use (data, not shape: the kernel reads
        # t_in samples), so these roads come from the very program simulate's do.
        t_in = n_inputs(sc)
        length = step_bucket(t_in, native.resolve(None))
        rows = [road_buffer(sc._replace(road=_road_spec(problem, k)), seeds, dtype, length)
                for k in group.ks]
        if len(rows) > 1 or rows[0].shape[0] == 1:  # joined on the host: no eager program
            rows = [np.asarray(r) for r in rows]
            roads = np.concatenate(rows if len(rows) > 1 else rows * 2, axis=0)
        else:
            roads = rows[0]
        data.append((roads, np.asarray(t_in, np.int32)))
    return tuple(data), _physics(problem, first_road_only)


def _case_vehicles(problem: DesignProblem, x, static=None):
    """Each case's vehicle for design points ``x (n, d)``: fields numbers or ``(n,)``; with
    ``static (n_cases,)`` each case's F_stat is given (computed on the host, as simulate does)."""
    base = vehicle_of(problem.space, x, problem.scenario.vehicle)
    out = []
    for i, case in enumerate(cases_lib.case_grid(problem.cases)):
        vehicle = base._replace(**{k: v for k, v in case.items()
                                   if k in cases_lib.VEHICLE_PARAMETERS})
        out.append(vehicle if static is None else vehicle._replace(static_force=static[i]))
    return out


def _lane_vehicle(vehicles, n_designs: int, dtype):
    """One vehicle per (case, design) system, case major: ``(n_cases · n_designs,)`` fields,
    or the vehicle itself when every system has the same numbers."""
    if len(vehicles) == 1 and not any(np.ndim(f) for f in vehicles[0]):
        return vehicles[0]

    def lanes(values):
        return jnp.concatenate([jnp.broadcast_to(jnp.asarray(v, dtype), (n_designs,))
                                for v in values])

    fields = {}
    for name in vehicles[0]._fields:
        values = [getattr(v, name) for v in vehicles]
        if all(v is None for v in values):
            fields[name] = None
        else:
            fields[name] = lanes([v if v is not None else vehicles[i].static_load
                                  for i, v in enumerate(values)])
    return type(vehicles[0])(**fields)


def _simulated(problem: DesignProblem, x, data, n_seeds: int) -> Metrics:
    """Metrics of design points ``x (n, d)`` in every case on every road, traced: fields
    ``(n_cases, n_seeds, n)`` (spectral: ``(n_cases, 1, n)``)."""
    per_speed, phys = data
    problem = problem._replace(scenario=problem.scenario._replace(vehicle=phys.vehicle))
    sc = problem.scenario
    dtype = check_dtype(problem.dtype)
    x = x.astype(dtype)
    n = x.shape[0]
    k_s, b_s = hardware(problem.space, x, nominal_vehicle(problem, x).sprung_mass)
    vehicles = _case_vehicles(problem, x, phys.static)
    n_cases = len(vehicles)
    per_case = [None] * n_cases
    weighted = sc.comfort == "weighted"
    for group, entry in zip(_groups(problem), per_speed):
        if problem.method == "spectral":
            freqs, amps = entry
            for i, k in zip(group.cases, group.k_of_case):
                acc, fdyn, travel = spectral_rms(k_s, b_s, freqs, amps[k], vehicle=vehicles[i],
                                                 weighted=weighted)
                nan = jnp.full_like(acc, jnp.nan)
                per_case[i] = Metrics(acc, fdyn, travel, nan, nan, nan,
                                      jnp.zeros(acc.shape, jnp.int32))
            continue
        roads, t_in = entry
        members = [vehicles[i] for i in group.cases]
        road_of = jnp.concatenate([jnp.repeat(jnp.arange(n_seeds, dtype=jnp.int32) + k * n_seeds,
                                              n) for k in group.k_of_case])
        sizes = jnp.stack([phys.n_settle, jnp.asarray(t_in, jnp.int32)])
        # Each (case, design) system discretized once, however many roads it drives.
        system = (jnp.arange(len(members))[:, None, None] * n
                  + jnp.zeros((1, n_seeds, 1), jnp.int32) + jnp.arange(n)).reshape(-1)
        m = lane_metrics(_lane_vehicle(members, n, dtype), jnp.tile(k_s, len(members)),
                         jnp.tile(b_s, len(members)), road_of, roads, sizes, phys.dt,
                         hold=sc.hold, comfort=sc.comfort, dtype=dtype,
                         kernel=native.resolve(None), system=system)
        for j, i in enumerate(group.cases):
            per_case[i] = Metrics(*(f.reshape(len(members), n_seeds, n)[j] for f in m))
    return Metrics(*(jnp.stack([jnp.reshape(getattr(m, f), (-1, n)) for m in per_case])
                     for f in Metrics._fields))


def point_statistics(problem: DesignProblem, metrics: Metrics, *, xp=np) -> dict:
    """``{metric: (n,)}``: each metric of ``metrics`` (fields ``(n_cases, n_seeds, n)``)
    reduced over roads × cases by the problem's statistic."""
    out = {}
    for name in METRICS:
        values = getattr(metrics, name)
        if xp is np:  # on the host the statistics are float64, whatever the simulation's dtype
            values = np.asarray(values, np.float64)
        values = values.reshape((-1,) + tuple(values.shape[2:]))
        out[name] = cases_lib.reduce(values, problem.statistic, problem.quantile, xp=xp)
    return out


def _constraint_values(problem: DesignProblem, stats: dict, limit) -> list:
    """g ≤ 0 where feasible, one ``(n,)`` per constraint."""
    out = []
    for metric, op, value in problem_constraints(problem):
        bound = limit if value is None else value
        out.append(stats[metric] - bound if op == "<=" else bound - stats[metric])
    return out


def _safety_limit(vehicle):
    """25 % of F_stat (eq. 3's limit), for numbers or arrays."""
    return (1.0 - SAFE_MARGIN) * vehicle.static_load


def make_objective(problem: DesignProblem):
    """``(objective, constraints)`` for NSGA-II; each maps ``(x (pop, d), data)`` to
    ``(pop, m)`` and ``(pop, n_con)`` (``constraints`` is None without constraints).

    ``data`` is :func:`objective_args`'. The simulator is traced into the caller's program, so
    JAX differentiates it and the program is cached on disk. The functions depend only on the
    problem's structure (:func:`_structure`): problems that differ in the vehicle, ``dt`` or the
    road's roughness share them, and with them NSGA-II's compiled generation; those numbers
    come in ``data``.
    """
    return _make_objective(_structure(problem))


@functools.lru_cache(maxsize=32)
def _make_objective(problem: DesignProblem):
    n_seeds = problem.n_seeds

    def statistics(x, data):
        m = _simulated(problem, x, data, n_seeds if problem.method == "time" else 1)
        stats = point_statistics(problem, m, xp=jnp)
        if m.acc_rms.shape[1] == 1:
            return stats
        # The one-road problem padded to this layout: the same reduction as its own program's
        # (over each case's first road), selected by data, so one compiled program serves both.
        first = point_statistics(problem, Metrics(*(f[:, :1] for f in m)), xp=jnp)
        return {k: jnp.where(data[1].first_road_only, first[k], v) for k, v in stats.items()}

    def objective(x, data):
        stats = statistics(x, data)
        return jnp.stack([stats[name] for name in problem.objectives], axis=-1)

    # What the functions compute is fixed by the structure: the key under which a later
    # process finds NSGA-II's compiled generation on disk (qcm_jax.programs).
    try:
        structure = programs._stable(problem)
    except programs._NotStable:
        structure = None
    if structure is not None:
        objective.cache_key = f"qcm_jax.optimize objective {structure}"
    if not problem_constraints(problem):
        return objective, None

    def constraints(x, data):
        stats = statistics(x, data)
        phys = data[1]
        if phys.static is not None:  # the nominal case's F_stat
            limit = (1.0 - SAFE_MARGIN) * phys.static[0]
        else:  # each design's own (its sprung mass varies)
            live = problem._replace(scenario=problem.scenario._replace(vehicle=phys.vehicle))
            limit = _safety_limit(nominal_vehicle(live, x.astype(check_dtype(problem.dtype))))
        return jnp.stack(_constraint_values(problem, stats, limit), axis=-1)

    if structure is not None:
        constraints.cache_key = f"qcm_jax.optimize constraints {structure}"
    return objective, constraints


def optimize(problem: DesignProblem, seeds, *, pop_size: int = 100, n_generations: int = 100,
             ga_seed: int = 0, callback=None, state=None, ref_point=None, layout: int = 1):
    """NSGA-II over the problem; returns the :class:`qcm_jax.nsga2.Result`.

    ``layout``: a one-road problem (``n_seeds = 1``) may run in the compiled generation of the
    same problem with ``layout`` roads (its road in every row, the statistics over the first
    row alone: the same numbers as its own program's), so that a study optimizing both (the
    robust front and the paper's one-road front) compiles NSGA-II once, at the price of
    simulating ``layout - 1`` unused roads per design.
    """
    validate_problem(problem)
    seeds = np.atleast_1d(np.asarray(seeds))
    if len(seeds) != problem.n_seeds:
        raise ValueError(f"seeds: {len(seeds)} given, the problem is set for {problem.n_seeds}")
    if layout > 1 and problem.n_seeds == 1 and problem.method == "time":
        host = problem._replace(n_seeds=int(layout))
        args = objective_args(host, np.repeat(seeds, layout), first_road_only=True)
    else:
        host, args = problem, objective_args(problem, seeds)
    objective, constraints = make_objective(host)
    return nsga2.minimize(
        objective, problem.space.lower, problem.space.upper, pop_size=pop_size,
        n_generations=n_generations, seed=ga_seed, constraints=constraints, callback=callback,
        state=state, ref_point=ref_point, args=(args,), dtype=check_dtype(problem.dtype),
    )


def evaluate_points(problem: DesignProblem, seeds, x) -> Metrics:
    """Metrics of design points ``x (n, d)`` by :func:`simulate` (the host's compiled
    programs) in every load case: fields ``(n_cases, n_seeds, n)`` (numpy)."""
    x = np.asarray(x, np.float64)
    vehicle = nominal_vehicle(problem, x)
    k_s, b_s = hardware(problem.space, x, vehicle.sprung_mass)
    vehicle = vehicle_of(problem.space, x, problem.scenario.vehicle)
    if not any(np.ndim(f) for f in vehicle):
        vehicle = None
    return cases_lib.evaluate(problem.scenario, k_s, b_s, seeds, problem.cases,
                              vehicle=vehicle, method=problem.method,
                              dtype=np.dtype(problem.dtype))


def feasible(problem: DesignProblem, x, stats: dict) -> np.ndarray:
    """Boolean ``(n,)``: every constraint of the problem holds for the points' statistics."""
    limit = _safety_limit(nominal_vehicle(problem, np.asarray(x, np.float64)))
    ok = np.ones(len(x), bool)
    for g in _constraint_values(problem, stats, limit):
        ok &= np.asarray(g) <= 0
    return ok


def nondominated(f: np.ndarray) -> np.ndarray:
    """Boolean mask of the rows of ``f (n, m)`` that no other row dominates (NaN rows: False).

    Exact duplicates of a non-dominated row are kept too. Rows are compared in blocks against
    the non-dominated set found so far (sorted by the first objective, a row can only be
    dominated by rows before it or equal in it), so a dense grid of 10⁵ points takes seconds.
    """
    f = np.asarray(f, np.float64)
    n = len(f)
    mask = np.zeros(n, bool)
    idx = np.flatnonzero(np.isfinite(f).all(axis=1)) if n else np.zeros(0, int)
    if idx.size == 0:
        return mask
    order = idx[np.lexsort(f[idx].T[::-1])]
    if f.shape[1] == 2:  # sorted by (f_1, f_2): kept where f_2 beats every earlier row's
        g = f[order]
        first = np.r_[True, (g[1:] != g[:-1]).any(axis=1)]  # the first of equal rows
        best = np.minimum.accumulate(np.r_[np.inf, g[:-1, 1]])  # min f_2 of earlier rows
        group = np.cumsum(first) - 1  # equal rows share their first row's verdict
        strict = (g[:, 1] < best) & first
        mask[order] = strict[np.flatnonzero(first)][group]
        return mask
    kept = np.zeros((0, f.shape[1]))
    block = 512
    for b0 in range(0, len(order), block):
        rows = order[b0:b0 + block]
        cand = f[rows]
        # dominated by a kept row, or by another row of the block
        beaten = _dominated_by(cand, kept) | _dominated_by(cand, cand)
        keep = ~beaten
        mask[rows[keep]] = True
        kept = np.concatenate([kept, cand[keep]])
    return mask


def _dominated_by(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Boolean ``(len(a),)``: some row of ``b`` dominates the row of ``a``."""
    if len(b) == 0:
        return np.zeros(len(a), bool)
    le = (b[None, :, :] <= a[:, None, :]).all(-1)
    lt = (b[None, :, :] < a[:, None, :]).any(-1)
    return (le & lt).any(1)


def pareto_polish(problem: DesignProblem, seeds, x, f, *, rounds: int = 6,
                  steps=(0.05, 0.02, 0.01, 0.005, 0.002, 0.001)):
    """Pareto-descent steps from each design; a step is kept only if it dominates and is
    feasible. Two objectives only (a front of three is returned as it is).

    In the normalized box u = (x − lower)/(upper − lower), take the gradients g1, g2 of
    log(f_1) and log(f_2) (:func:`_log_gradients`: central differences through the simulator's
    compiled programs), the min-norm convex combination d = −(α g1 + (1−α) g2), and try the
    step lengths ``steps`` along d/|d|; the longest that lands on a design dominating the
    current one is taken. Repeated ``rounds`` times; designs at a Pareto-stationary point stay
    where they are, and a design that found no dominating step stops there (its next round
    would repeat the last), so each round after the first takes the gradients of the designs
    that moved only. Gradients and candidates are evaluated by :func:`evaluate_points` in
    blocks of one size (:func:`_block_statistics`): one kernel shape whatever moves.

    Args:
        x: ``(n, d)`` design points. f: ``(n, 2)`` their objectives (the problem's
            statistic, as :func:`point_statistics` gives them).

    Returns:
        ``(x_new, f_new, improved)``: same shapes and a boolean mask of designs that moved.
    """
    x = np.asarray(x, np.float64).copy()
    f = np.asarray(f, np.float64).copy()
    improved = np.zeros(len(x), bool)
    if len(problem.objectives) != 2 or len(x) == 0:
        return x, f, improved
    seeds = np.atleast_1d(seeds)
    lo, hi = problem.space.lower, problem.space.upper
    n, n_steps = len(x), len(steps)
    active = np.ones(n, bool)  # designs whose gradient is needed: all, then those that moved
    for _ in range(rounds):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        u = (x[idx] - lo) / (hi - lo)
        g = _log_gradients(problem, seeds, u)  # (n_active, obj, var), in u
        g1, g2 = g[:, 0], g[:, 1]
        diff = g1 - g2
        alpha = np.clip(np.einsum("ij,ij->i", g2 - g1, g2) /
                        np.maximum(np.einsum("ij,ij->i", diff, diff), 1e-30), 0.0, 1.0)
        d = -(alpha[:, None] * g1 + (1 - alpha[:, None]) * g2)
        norm = np.linalg.norm(d, axis=1)
        movable = np.isfinite(norm) & (norm > 1e-9)
        if not movable.any():
            break
        direction = np.where(movable[:, None], d / np.maximum(norm, 1e-30)[:, None], 0.0)
        cand_u = np.clip(u[:, None, :] + np.asarray(steps)[None, :, None] * direction[:, None],
                         0.0, 1.0)
        cand_x = (lo + cand_u * (hi - lo)).reshape(idx.size * n_steps, -1)
        stats = _block_statistics(problem, seeds, cand_x)
        cand_f = np.stack([stats[k] for k in problem.objectives], -1).reshape(-1, n_steps, 2)
        ok = feasible(problem, cand_x, stats).reshape(-1, n_steps)
        dominates = (cand_f <= f[idx, None]).all(-1) & (cand_f < f[idx, None]).any(-1)
        dominates &= movable[:, None] & ok
        first = np.argmax(dominates, axis=1)
        moved = dominates[np.arange(idx.size), first]
        cand_x = cand_x.reshape(idx.size, n_steps, -1)
        x[idx[moved]] = cand_x[moved, first[moved]]
        f[idx[moved]] = cand_f[moved, first[moved]]
        improved[idx[moved]] = True
        # A design that found no dominating step stays where it is and its next round would
        # repeat this one: only the designs that moved need a new gradient.
        active[:] = False
        active[idx[moved]] = True
    return x, f, improved


# Designs per call of the polish's evaluations (gradient points and candidate steps alike):
# one compiled kernel shape serves every round, whether it moves the whole front or three
# designs.
POLISH_BLOCK = 96
# The half-width of the polish's central differences, in the normalized box u ∈ [0, 1].
POLISH_DIFFERENCE = 1e-3


def _block_statistics(problem: DesignProblem, seeds, x) -> dict:
    """:func:`point_statistics` of design points ``x (n, d)`` simulated by
    :func:`evaluate_points` in blocks of :data:`POLISH_BLOCK` (the last padded with copies of
    its last point); ``{metric: (n,)}`` float64."""
    n = len(x)
    take = np.minimum(np.arange(-(-n // POLISH_BLOCK) * POLISH_BLOCK), n - 1)
    parts = [evaluate_points(problem, seeds, x[take[b0:b0 + POLISH_BLOCK]])
             for b0 in range(0, take.size, POLISH_BLOCK)]
    metrics = Metrics(*(np.concatenate(fields, axis=-1)[..., :n] for fields in zip(*parts)))
    return point_statistics(problem, metrics)


def _log_gradients(problem: DesignProblem, seeds, u) -> np.ndarray:
    """Gradients of log f (the objectives) at normalized designs ``u (n, d)`` with respect to
    u, ``(n, n_obj, d)``: central differences of half-width :data:`POLISH_DIFFERENCE`, one-sided
    where u is within it of a bound (the difference never leaves the box).

    Differences rather than JAX's forward mode: the gradient only chooses the direction of the
    polish's steps, each kept only if the design it lands on dominates, and differences run in
    the simulation programs already compiled (2·d simulations per design), where the JVP was a
    program of its own (~4 s to compile on 2 cores, ~3 s to run for the paper's front). The
    error is second order in the width inside the box (4e-5 relative on the paper's problem)
    and first order at a bound (~2 % at f_ns = 1 Hz); a float32 objective's rounding (~1e-6
    relative) adds ~1e-3 relative.
    """
    n, d = u.shape
    h = POLISH_DIFFERENCE * np.eye(d)
    up = np.clip(u[:, None, :] + h, 0.0, 1.0)  # (n, d, d): point j moves variable j
    down = np.clip(u[:, None, :] - h, 0.0, 1.0)
    lo, hi = problem.space.lower, problem.space.upper
    pts = lo + np.concatenate([up, down], axis=1).reshape(-1, d) * (hi - lo)
    stats = _block_statistics(problem, seeds, pts)
    log_f = np.log(np.stack([stats[k] for k in problem.objectives], -1))
    log_f = log_f.reshape(n, 2, d, -1)  # (design, up/down, variable, objective)
    width = np.einsum("njj->nj", up - down)  # (n, d)
    return np.swapaxes((log_f[:, 0] - log_f[:, 1]) / width[..., None], 1, 2)
