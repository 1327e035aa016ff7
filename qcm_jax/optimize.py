"""The suspension design problem (eqs. 16–18) solved with NSGA-II, and a gradient polish.

Find x = (f_ns, ξ_s) in [1, 4] Hz × [0.1, 0.9] minimizing (RMS z̈_s, RMS F_dyn), each taken
on one road (as the paper) or as a Monte Carlo statistic over several road seeds (a robust
front). The objective is the simulator itself, traced inside NSGA-II's compiled generation; the
roads are passed in as arguments so that one compiled step serves any seeds.

Beyond the paper: JAX differentiates the simulator, so each point of the final front can take
Pareto-descent steps (the min-norm combination of the two gradients, Désidéri's MGDA, which
decreases both objectives at once); a step is kept only if the new design dominates the old one.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from qcm_jax import native, nsga2
from qcm_jax import road as road_lib
from qcm_jax.criteria import COMFORT_LIMIT, safety_limit
from qcm_jax.simulate import (
    Scenario,
    batch_metrics,
    check_dtype,
    drive,
    settle_steps,
    simulate,
    simulate_lanes,
    validate_scenario,
)
from qcm_jax.spectral import harmonic_frequencies_hz, spectral_rms
from qcm_jax.vehicle import stiffness_damping

__all__ = ["DesignProblem", "Front", "evaluate_designs", "make_objective", "optimize",
           "pareto_polish", "nondominated", "validate_problem"]


class DesignProblem(NamedTuple):
    """What is optimized (static: it selects the compiled objective).

    Attributes:
        scenario: the simulation settings.
        fn_bounds: (lower, upper) f_ns in Hz (eq. 17).
        xi_bounds: (lower, upper) ξ_s (eq. 18).
        n_seeds: number of roads the statistic is taken over (1 = the paper's single road).
        statistic: ``"mean"`` or ``"quantile"`` over the roads.
        quantile: used when statistic is ``"quantile"``.
        constrained: require acc < 0.315 m/s² and F_dyn < the safety limit (feasibility-first).
        method: ``"time"`` or ``"spectral"``.
        dtype: ``"float32"`` or ``"float64"``.
    """

    scenario: Scenario = Scenario()
    fn_bounds: tuple = (1.0, 4.0)
    xi_bounds: tuple = (0.1, 0.9)
    n_seeds: int = 1
    statistic: str = "mean"
    quantile: float = 0.9
    constrained: bool = False
    method: str = "time"
    dtype: str = "float32"


class Front(NamedTuple):
    """A set of designs with their objectives, sorted by acc.

    Attributes:
        x: ``(n, 2)`` (f_ns Hz, ξ_s).
        f: ``(n, 2)`` (RMS z̈_s m/s², RMS F_dyn N), the optimized statistic.
    """

    x: np.ndarray
    f: np.ndarray


def validate_problem(problem: DesignProblem) -> None:
    """``ValueError`` naming the bound for anything outside physical sense."""
    (f_lo, f_hi), (x_lo, x_hi) = problem.fn_bounds, problem.xi_bounds
    for name, lo, hi in (("fn", f_lo, f_hi), ("xi", x_lo, x_hi)):
        if not (np.isfinite(lo) and np.isfinite(hi)) or lo <= 0:
            raise ValueError(f"{name}_min = {lo:g}: must be a finite number > 0")
        if lo >= hi:
            raise ValueError(f"{name}_min = {lo:g} must be below {name}_max = {hi:g}")
    if problem.statistic not in ("mean", "quantile"):
        raise ValueError(f"statistic = {problem.statistic!r}: expected mean or quantile")
    if not 0 < problem.quantile < 1:
        raise ValueError(f"quantile = {problem.quantile:g}: must be in (0, 1)")
    if problem.method not in ("time", "spectral"):
        raise ValueError(f"method = {problem.method!r}: expected time or spectral")
    k_hi, _ = stiffness_damping(problem.scenario.vehicle.sprung_mass, f_hi, x_hi)
    validate_scenario(problem.scenario, np.array([k_hi]))


def problem_roads(problem: DesignProblem, seeds) -> jax.Array:
    """The input sequences of the problem's roads, ``(max(2, n_seeds), T_in)``.

    A single road is duplicated so that the kernel's batch never has a length-1 axis: the
    objective's arithmetic is then bit-identical to :func:`~qcm_jax.simulate.simulate`'s.
    """
    dtype = check_dtype(problem.dtype)
    sc = problem.scenario
    roads = drive(sc, road_lib.road_samples(sc.road, seeds, sc.speed, sc.dt, dtype=dtype))
    if roads.shape[0] == 1:
        roads = jnp.concatenate([roads, roads], axis=0)
    return roads


@functools.lru_cache(maxsize=32)
def make_objective(problem: DesignProblem, *, differentiable: bool = True):
    """``(objective, constraints)`` for NSGA-II; each maps ``(x (pop, 2), roads)`` to arrays.

    ``differentiable=True`` (NSGA-II, the gradient polish): the simulator is traced into the
    caller's program, so JAX differentiates it and the program is cached on disk.
    ``differentiable=False``: the time-domain simulations are a host callback into
    :func:`~qcm_jax.simulate.simulate`'s own compiled programs, so the caller's program
    compiles no simulator (measured: it saves ~2 s of a cold ``reproduce`` and costs ~6 s of
    every warm one, since JAX cannot cache a program with a host callback; the polish's line
    search uses it). Both give the same numbers bit for bit (tested). Cached per problem, so
    repeated runs reuse the compiled NSGA-II step.
    """
    sc = problem.scenario
    dtype = check_dtype(problem.dtype)
    n_settle = settle_steps(sc)
    n_seeds = problem.n_seeds
    kernel = native.resolve(None)

    def simulated(x, roads):  # host side: (acc, fdyn), each (n_roads, pop)
        x = np.asarray(x, dtype)
        roads = np.asarray(roads)
        k_s, b_s = stiffness_damping(sc.vehicle.sprung_mass, x[:, 0], x[:, 1])
        k_s, b_s = np.asarray(k_s, dtype), np.asarray(b_s, dtype)
        m = simulate_lanes(sc, k_s, b_s, roads, n_settle=n_settle, dtype=dtype, kernel=kernel)
        return np.asarray(m.acc_rms), np.asarray(m.fdyn_rms)

    def rms_per_road(x, roads):
        x = x.astype(dtype)
        if problem.method == "spectral":
            k_s, b_s = stiffness_damping(sc.vehicle.sprung_mass, x[:, 0], x[:, 1])
            freqs, amps = roads
            acc, fdyn, _ = spectral_rms(k_s, b_s, freqs, amps, vehicle=sc.vehicle,
                                        weighted=sc.comfort == "weighted")
            return acc[None], fdyn[None]
        if not differentiable:
            shape = jax.ShapeDtypeStruct((roads.shape[0], x.shape[0]), dtype)
            acc, fdyn = jax.pure_callback(simulated, (shape, shape), x, roads,
                                          vmap_method="sequential")
            return acc[:n_seeds], fdyn[:n_seeds]
        k_s, b_s = stiffness_damping(sc.vehicle.sprung_mass, x[:, 0], x[:, 1])
        m = batch_metrics(sc, k_s, b_s, roads, n_settle=n_settle, dtype=dtype, kernel=kernel)
        return m.acc_rms[:n_seeds], m.fdyn_rms[:n_seeds]

    def statistic(values):
        if problem.statistic == "mean" or values.shape[0] == 1:
            return jnp.mean(values, axis=0)
        return jnp.quantile(values, problem.quantile, axis=0)

    def objective(x, roads):
        acc, fdyn = rms_per_road(x, roads)
        return jnp.stack([statistic(acc), statistic(fdyn)], axis=-1)

    if not problem.constrained:
        return objective, None
    limit = safety_limit(sc.vehicle.static_load)

    def constraints(x, roads):
        f = objective(x, roads)
        return jnp.stack([f[:, 0] - COMFORT_LIMIT, f[:, 1] - limit], axis=-1)

    return objective, constraints


def objective_args(problem: DesignProblem, seeds):
    """The data argument of the objective: road inputs (time) or harmonics (spectral)."""
    if problem.method == "spectral":
        freqs, amps = harmonic_frequencies_hz(problem.scenario)
        dtype = check_dtype(problem.dtype)
        return (jnp.asarray(freqs, dtype), jnp.asarray(amps, dtype))
    return problem_roads(problem, seeds)


def optimize(problem: DesignProblem, seeds, *, pop_size: int = 100, n_generations: int = 100,
             ga_seed: int = 0, callback=None, state=None, ref_point=None):
    """NSGA-II over the problem; returns the :class:`qcm_jax.nsga2.Result`."""
    validate_problem(problem)
    seeds = np.atleast_1d(np.asarray(seeds))
    if len(seeds) != problem.n_seeds:
        raise ValueError(f"seeds: {len(seeds)} given, the problem is set for {problem.n_seeds}")
    objective, constraints = make_objective(problem)
    lower = [problem.fn_bounds[0], problem.xi_bounds[0]]
    upper = [problem.fn_bounds[1], problem.xi_bounds[1]]
    return nsga2.minimize(
        objective, lower, upper, pop_size=pop_size, n_generations=n_generations, seed=ga_seed,
        constraints=constraints, callback=callback, state=state, ref_point=ref_point,
        args=(objective_args(problem, seeds),), dtype=check_dtype(problem.dtype),
    )


def evaluate_designs(scenario: Scenario, fn_hz, xi, seeds, *, method="time", dtype=np.float32):
    """Per-seed metrics of designs given as (f_ns, ξ_s): :func:`simulate` on (k_s, b_s)."""
    k_s, b_s = stiffness_damping(scenario.vehicle.sprung_mass, np.asarray(fn_hz, np.float64),
                                 np.asarray(xi, np.float64))
    return simulate(scenario, k_s, b_s, seeds, method=method, dtype=dtype)


def nondominated(f: np.ndarray) -> np.ndarray:
    """Boolean mask of the rows of ``f (n, 2)`` that no other row dominates (NaN rows: False)."""
    f = np.asarray(f, np.float64)
    ok = np.isfinite(f).all(axis=1)
    mask = np.zeros(len(f), bool)
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return mask
    order = idx[np.lexsort((f[idx, 1], f[idx, 0]))]
    best = np.inf
    for i in order:  # sorted by f0 then f1: a point is kept if it beats every earlier f1
        if f[i, 1] < best:
            mask[i] = True
            best = f[i, 1]
    # exact duplicates of a kept point are also non-dominated
    kept = f[mask]
    for i in idx:
        if not mask[i] and ((kept == f[i]).all(axis=1)).any():
            mask[i] = True
    return mask


def pareto_polish(problem: DesignProblem, seeds, x, f, *, rounds: int = 6,
                  steps=(0.05, 0.02, 0.01, 0.005, 0.002, 0.001)):
    """Pareto-descent steps from each design; a step is kept only if it dominates.

    In the normalized box u = (x − lower)/(upper − lower), take the gradients g1, g2 of
    log(acc) and log(F_dyn) (forward mode: two JVPs for the whole set), the min-norm convex
    combination d = −(α g1 + (1−α) g2), and try the step lengths ``steps`` along d/|d|; the
    longest that lands on a design dominating the current one is taken. Repeated ``rounds``
    times; designs at a Pareto-stationary point stay where they are.

    Args:
        x: ``(n, 2)`` designs (f_ns Hz, ξ_s). f: ``(n, 2)`` their objectives.

    Returns:
        ``(x_new, f_new, improved)``: same shapes and a boolean mask of designs that moved.
    """
    objective, _ = make_objective(problem)
    args = objective_args(problem, np.atleast_1d(seeds))
    lo = np.array([problem.fn_bounds[0], problem.xi_bounds[0]])
    hi = np.array([problem.fn_bounds[1], problem.xi_bounds[1]])
    dtype = check_dtype(problem.dtype)
    x = np.asarray(x, np.float64).copy()
    f = np.asarray(f, np.float64).copy()
    improved = np.zeros(len(x), bool)
    n, n_steps = len(x), len(steps)
    grads = _polish_gradients(objective)
    evaluate = jax.jit(make_objective(problem, differentiable=False)[0])  # same numbers
    for _ in range(rounds):
        g = np.asarray(grads(jnp.asarray(x, dtype), args), np.float64)  # (n, obj, var)
        g = g * (hi - lo)  # chain rule into normalized u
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
        u = (x - lo) / (hi - lo)
        cand_u = np.clip(u[:, None, :] + np.asarray(steps)[None, :, None] * direction[:, None],
                         0.0, 1.0)
        cand_x = lo + cand_u * (hi - lo)
        cand_f = np.asarray(evaluate(jnp.asarray(cand_x.reshape(-1, 2), dtype), args),
                            np.float64).reshape(n, n_steps, 2)
        dominates = (cand_f <= f[:, None]).all(-1) & (cand_f < f[:, None]).any(-1)
        dominates &= movable[:, None]
        first = np.argmax(dominates, axis=1)
        take = dominates[np.arange(n), first]
        x[take] = cand_x[take, first[take]]
        f[take] = cand_f[take, first[take]]
        improved |= take
        if not take.any():
            break
    return x, f, improved


@functools.lru_cache(maxsize=8)
def _polish_gradients(objective):
    def log_objective(x, args):
        return jnp.log(objective(x, args))

    @jax.jit
    def grads(x, args):
        # Designs are independent: one JVP per variable gives every design's column at once.
        cols = [jax.jvp(lambda z: log_objective(z, args), (x,),
                        (jnp.zeros_like(x).at[:, j].set(1.0),))[1] for j in range(x.shape[1])]
        return jnp.stack(cols, axis=-1)  # (n, n_obj, n_var)

    return grads
