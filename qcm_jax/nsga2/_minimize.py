"""`minimize`: validated entry point that runs the compiled generations.

Generations run `CHUNK` (16) at a time in one compiled `lax.scan`; the initial population is
evaluated by the first step. A callback is then called once per generation, with that
generation's state, after each chunk (so a progress bar moves in steps of 16); it can save
checkpoints and stop the run after any generation. One compiled function serves every way of
driving a run, so results do not depend on the callback, the chunking or resuming, and the
objective is compiled once per (objective, constraints, options, shapes). Python dispatch
per generation was a third of a pop-100 ZDT generation; chunks remove it. With three or more
objectives the per-generation hypervolume is computed here, on the host, after each chunk
(`_with_hypervolume`); with two it is computed in the compiled step.
"""

from __future__ import annotations

import operator
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ._algorithm import (
    CHUNK,
    DEFAULT_MUTATION,
    MUTATIONS,
    History,
    Options,
    Result,
    State,
    _advance,
    _blank_state,
    _record,
    _unpack,
)
from ._indicators import hypervolume

__all__ = ["minimize", "state_to_arrays", "state_from_arrays", "final_front", "DEFAULT_MUTATION"]


def state_to_arrays(state: State) -> dict[str, np.ndarray]:
    """The state as a dict of numpy arrays, e.g. for `numpy.savez(path, **d)`."""
    return {name: np.asarray(value) for name, value in state._asdict().items()}


def state_from_arrays(arrays: Any) -> State:
    """Inverse of `state_to_arrays` (accepts a dict or an open `.npz`); dtypes are kept."""
    missing = [name for name in State._fields if name not in arrays]
    if missing:
        raise ValueError(f"arrays: missing state fields {missing}; expected {list(State._fields)}")
    return State(**{name: jnp.asarray(np.asarray(arrays[name])) for name in State._fields})


def final_front(state: State) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The first front of a state's population: unique rows of x, sorted by f[:, 0] then f[:, 1:].

    Rows with non-finite objectives are dropped. When no individual is feasible, the first front
    is the set of least-violating ones.
    """
    x, f, violation, rank = (np.asarray(a) for a in (state.x, state.f, state.violation, state.rank))
    valid = np.all(np.isfinite(f), axis=1) & ~np.isnan(violation)
    if not np.any(valid):
        return x[:0], f[:0], violation[:0]
    on_front = valid & (rank == rank[valid].min())
    x, f, violation = x[on_front], f[on_front], violation[on_front]
    _, first = np.unique(x, axis=0, return_index=True)
    first = np.sort(first)
    x, f, violation = x[first], f[first], violation[first]
    order = np.lexsort(f.T[::-1])
    return x[order], f[order], violation[order]


def _with_hypervolume(stacked: State, n_active: int) -> State:
    """A chunk's stacked states with `hypervolume` filled in on the host (three or more
    objectives, which the compiled step leaves NaN): `hypervolume` in float64 of each state's
    feasible rows against its ref_point, stored in the state's dtype. ~0.1 ms a generation at
    pop 100 and 3 objectives, ~1 ms at pop 1,000 (`_indicators._volume_3d`), while the device
    runs the next chunk."""
    f, violation, ref = (np.asarray(a) for a in (stacked.f, stacked.violation, stacked.ref_point))
    hv = np.asarray(stacked.hypervolume).copy()
    for i in range(n_active):
        if np.all(np.isfinite(ref[i])):  # not when no initial row had finite objectives
            feasible = violation[i] <= 0  # NaN violation: not feasible; NaN f rows add nothing
            hv[i] = hypervolume(f[i][feasible], ref[i])
    return stacked._replace(hypervolume=hv)


def _seed_key(seed: int) -> np.ndarray:
    """``jax.random.key_data(jax.random.key(seed))`` for a seed in [0, 2**32), made on the
    host: (0, seed) as uint32 (two small programs fewer to trace and look up per process)."""
    return np.array([0, seed], np.uint32)


def _check_int(name, value, minimum):
    try:
        value = operator.index(value)
    except TypeError:
        raise ValueError(f"{name} must be an integer, got {value!r}") from None
    if value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")
    return value


def _check_output(name, shape_dtype, pop_size, what):
    shape = getattr(shape_dtype, "shape", None)
    dtype = getattr(shape_dtype, "dtype", None)
    if shape is None or len(shape) != 2 or shape[0] != pop_size:
        raise ValueError(
            f"{name} must map x of shape ({pop_size}, n_var) to an array of shape "
            f"({pop_size}, {what}), got {shape}"
        )
    if not (jnp.issubdtype(dtype, jnp.floating) or jnp.issubdtype(dtype, jnp.integer)):
        raise ValueError(f"{name} must return real numbers, got dtype {dtype}")
    return shape[1]


def _validate(
    objective, lower, upper, pop_size, n_generations, seed, constraints, mutation,
    pareto_fraction, ref_point, callback, args, dtype, refill_duplicates, eliminate_duplicates,
    infeasible_reserve=None, snap_extremes=None,
):
    try:
        dtype = np.dtype(dtype)
    except TypeError:
        raise ValueError(f"dtype must be float32 or float64, got {dtype!r}") from None
    if dtype not in (np.float32, np.float64):
        raise ValueError(f"dtype must be float32 or float64, got {dtype}")
    if dtype == np.float64 and not jax.config.jax_enable_x64:
        raise ValueError("dtype float64 needs jax.config.update('jax_enable_x64', True)")
    if not callable(objective):
        raise ValueError(f"objective must be callable, got {objective!r}")
    if constraints is not None and not callable(constraints):
        raise ValueError(f"constraints must be callable or None, got {constraints!r}")
    if callback is not None and not callable(callback):
        raise ValueError(f"callback must be callable or None, got {callback!r}")
    pop_size = _check_int("pop_size", pop_size, 4)
    if pop_size % 2:
        raise ValueError(f"pop_size must be even (SBX makes children in pairs), got {pop_size}")
    n_generations = _check_int("n_generations", n_generations, 1)
    seed = _check_int("seed", seed, 0)
    if seed >= 2**32:  # JAX keeps a seed's low 32 bits: 2**32 would silently rerun seed 0
        raise ValueError(f"seed must be < 2**32 (4294967296), got {seed}")
    if refill_duplicates not in (None, True, False):
        raise ValueError(
            f"refill_duplicates must be None, True or False, got {refill_duplicates!r}"
        )
    if infeasible_reserve is not None and not (
        isinstance(infeasible_reserve, (int, float)) and 0.0 <= infeasible_reserve < 1.0
    ):
        raise ValueError(
            f"infeasible_reserve must be None or in [0, 1), got {infeasible_reserve!r}"
        )
    if snap_extremes not in (None, True, False):
        raise ValueError(f"snap_extremes must be None, True or False, got {snap_extremes!r}")
    if refill_duplicates and not eliminate_duplicates:
        raise ValueError("refill_duplicates=True needs eliminate_duplicates=True, got False")
    if mutation not in MUTATIONS:
        raise ValueError(f"mutation must be one of {MUTATIONS}, got {mutation!r}")
    if pareto_fraction is not None and not (0.0 < float(pareto_fraction) <= 1.0):
        raise ValueError(f"pareto_fraction must be None or in (0, 1], got {pareto_fraction!r}")
    lower_np = np.asarray(lower, dtype=float)
    upper_np = np.asarray(upper, dtype=float)
    if lower_np.ndim != 1 or lower_np.size == 0:
        raise ValueError(f"lower must be a non-empty 1-D array, got shape {lower_np.shape}")
    if upper_np.shape != lower_np.shape:
        raise ValueError(
            f"upper must have the shape of lower {lower_np.shape}, got {upper_np.shape}"
        )
    if not (np.all(np.isfinite(lower_np)) and np.all(np.isfinite(upper_np))):
        raise ValueError("lower and upper must be finite")
    bad = np.flatnonzero(lower_np >= upper_np)
    if bad.size:
        i = int(bad[0])
        raise ValueError(
            f"lower must be < upper for every variable; variable {i}: "
            f"lower={lower_np[i]}, upper={upper_np[i]}"
        )
    probe = jax.ShapeDtypeStruct((pop_size, lower_np.size), dtype)
    try:
        # The function itself, not a lambda around it: JAX caches its trace by function, so a
        # second run with the same objective skips it (~3 ms a call at pop 100, DTLZ2).
        out = jax.eval_shape(objective, probe, *args)
    except Exception as error:  # say which argument failed; its own type, not a ValueError
        error.add_note(f"raised by the objective traced on x of shape {probe.shape}")
        raise
    n_obj = _check_output("objective", out, pop_size, "n_obj")
    if n_obj < 2:
        raise ValueError(f"objective must return at least 2 objectives, got {n_obj}")
    if constraints is not None:
        try:
            out = jax.eval_shape(constraints, probe, *args)
        except Exception as error:
            error.add_note(f"raised by the constraints traced on x of shape {probe.shape}")
            raise
        _check_output("constraints", out, pop_size, "n_con")
    if ref_point is not None:
        ref_np = np.asarray(ref_point, dtype=float)
        if ref_np.shape != (n_obj,) or not np.all(np.isfinite(ref_np)):
            raise ValueError(
                f"ref_point must be {n_obj} finite numbers (one per objective), got {ref_point!r}"
            )
    return pop_size, n_generations, seed, lower_np, upper_np, dtype, n_obj


def _check_state(state, pop_size, n_var, n_obj, n_generations, dtype):
    if not isinstance(state, State):
        raise ValueError(f"state must be a State (see state_from_arrays), got {type(state)}")
    if tuple(state.x.shape) != (pop_size, n_var) or tuple(state.f.shape) != (pop_size, n_obj):
        raise ValueError(
            f"state holds x {tuple(state.x.shape)} and f {tuple(state.f.shape)}; this call "
            f"needs x ({pop_size}, {n_var}) and f ({pop_size}, {n_obj})"
        )
    if state.x.dtype != dtype:
        raise ValueError(f"state has dtype {state.x.dtype}, this call uses {dtype}")
    generation = int(state.generation)
    if generation > n_generations:
        raise ValueError(
            f"n_generations ({n_generations}) is below the state's generation ({generation})"
        )
    return generation


def minimize(
    objective: Callable[..., jax.Array],
    lower: Any,
    upper: Any,
    *,
    pop_size: int = 100,
    n_generations: int = 200,
    seed: int = 0,
    constraints: Callable[..., jax.Array] | None = None,
    mutation: str = DEFAULT_MUTATION,
    pareto_fraction: float | None = None,
    ref_point: Any = None,
    callback: Callable[[int, State], Any] | None = None,
    state: State | None = None,
    args: tuple = (),
    crossover_prob: float = 0.9,
    crossover_eta: float = 15.0,
    mutation_eta: float = 20.0,
    mutation_prob: float | None = None,
    mutation_individual_prob: float = 0.9,
    sigma_init: float = 0.1,
    eliminate_duplicates: bool = True,
    dtype: Any = jnp.float32,
    refill_duplicates: bool | None = None,
    infeasible_reserve: float | None = None,
    snap_extremes: bool | None = None,
) -> Result:
    """Minimize several objectives over a box with NSGA-II (Deb et al. 2002).

    Args:
        objective: `objective(x, *args)`: (pop_size, n_var) -> (pop_size, n_obj), jittable,
            n_obj >= 2. NaN (or infinite) rows count as worst. Reusing the same function
            object (and shapes, options) reuses the compiled step; pass varying data via args.
        lower, upper: (n_var,) finite bounds, lower < upper.
        pop_size: even population size >= 4.
        n_generations: total generations (a resumed run continues up to this number).
        seed: integer in [0, 2**32); the same seed gives bit-identical results.
        constraints: optional `constraints(x, *args)` -> (pop_size, n_con), feasible where
            every g <= 0; handled feasibility-first on the sum of positive g.
        mutation: "mixed" (default: each mutated offspring gets pymoo's PM, 3 in 4, or
            evosax's Gaussian with twice the parents' standard deviation of each variable as
            its step; chosen on the peer suite of benchmarks/README.md), "polynomial"
            (pymoo's PM, eta = mutation_eta: with the other defaults, pymoo's NSGA-II),
            "gaussian_one_fifth" (evosax Gaussian, global step by the one-fifth rule) or
            "gaussian_self_adaptive" (evosax Gaussian, per-individual log-normal self-adapted
            step).
        pareto_fraction: None for plain NSGA-II, or p in (0, 1] for controlled elitism.
        ref_point: (n_obj,) hypervolume reference point for `history`, fixed over the run;
            None: nadir of the initial population plus 10 % of its nadir - ideal range.
            Ignored when resuming (the state keeps its own).
        callback: `callback(generation, state)` for every generation (state fields as numpy
            arrays), called after each compiled chunk of 16; return True to stop there: the
            result is that generation's, exactly as if n_generations had been it.
        state: a state from an earlier run (e.g. `state_from_arrays(np.load(path))`): continue
            from its generation; with the same objective, args and options the result equals
            the uninterrupted run's exactly (seed and ref_point then come from the state).
        args: extra pytree arguments passed to objective and constraints.
        crossover_prob, crossover_eta: SBX settings (pymoo's 0.9 and 15).
        mutation_eta: polynomial mutation's distribution index (pymoo's 20).
        mutation_prob: per-variable mutation probability; None: min(0.5, 1 / n_var).
        mutation_individual_prob: probability that an offspring is mutated at all (pymoo's
            NSGA-II: `PM(prob=0.9)`).
        sigma_init: initial Gaussian step as a fraction of each variable's range.
        eliminate_duplicates: place offspring identical (in x) to another individual last.
        dtype: float32 (default, whatever jax_enable_x64 says) or float64 (needs x64).
        refill_duplicates: breed again for offspring identical to a parent or an earlier
            offspring, as pymoo does (see `Options`); None: on for "polynomial" only.
        infeasible_reserve: with constraints (and plain survival), the fraction of the
            survivors kept for the best infeasible rows, by Pareto fronts of (f, violation)
            (see `Options`); None: 0 (off; 0.1 keeps OSY's first generations' infeasible
            regions, at a tenth of a constrained front's points).
        snap_extremes: with constraints, children of the first front's extremes land on a
            bound with probability 1/4 per mutated variable (see `Options`); None: on for
            "mixed" only.

    Returns:
        `Result(x, f, violation, history, state)`; x, f are the final first front without
        duplicates sorted by f[:, 0]; history covers the generations run by this call.

    Raises:
        ValueError: before anything runs, naming the offending argument.
    """
    pop_size, n_generations, seed, lower_np, upper_np, dtype, n_obj = _validate(
        objective, lower, upper, pop_size, n_generations, seed, constraints, mutation,
        pareto_fraction, ref_point, callback, args, dtype, refill_duplicates,
        eliminate_duplicates, infeasible_reserve, snap_extremes,
    )
    options = Options(
        mutation=mutation,
        pareto_fraction=None if pareto_fraction is None else float(pareto_fraction),
        crossover_prob=float(crossover_prob),
        crossover_eta=float(crossover_eta),
        mutation_eta=float(mutation_eta),
        mutation_prob=None if mutation_prob is None else float(mutation_prob),
        mutation_individual_prob=float(mutation_individual_prob),
        sigma_init=float(sigma_init),
        eliminate_duplicates=bool(eliminate_duplicates),
        refill_duplicates=None if refill_duplicates is None else bool(refill_duplicates),
        infeasible_reserve=None if infeasible_reserve is None else float(infeasible_reserve),
        snap_extremes=None if snap_extremes is None else bool(snap_extremes),
    )
    args = tuple(args)
    statics = dict(objective=objective, constraints=constraints, options=options)
    fresh = state is None
    if fresh:
        key = _seed_key(seed)
        state = _blank_state(
            key, lower_np.astype(dtype), upper_np.astype(dtype), ref_point, pop_size, n_obj,
            options.sigma_init,
        )  # generation -1: its step evaluates the initial population
        start = -1
    else:
        start = _check_state(state, pop_size, lower_np.size, n_obj, n_generations, dtype)

    steps = []
    stopped = False
    pending = None
    while start < n_generations and not stopped:
        n_active = min(CHUNK, n_generations - start)
        last, packed = pending or _advance(state, n_active, args, **statics)
        pending = None
        following = start + n_active
        if following < n_generations:
            # The next chunk is dispatched before this one's host work (the hypervolume, the
            # records, the callback), so that the two overlap. The step never reads
            # `hypervolume`, so starting it from the device's NaN changes nothing; a callback
            # that stops the run leaves it unused.
            pending = _advance(last, min(CHUNK, n_generations - following), args, **statics)
        stacked = _unpack(packed, last)  # numpy; waits for this chunk only
        if n_obj > 2:
            stacked = _with_hypervolume(stacked, n_active)
            # The padded steps repeat the last active one, which is the chunk's last state.
            last = last._replace(hypervolume=jnp.asarray(stacked.hypervolume[n_active - 1]))
        state = last
        if callback is None:
            chunk_records = [np.asarray(r)[:n_active] for r in _record(stacked)]
            steps.extend(zip(*chunk_records))
        else:
            for i in range(n_active):
                state_i = State(*(a[i] for a in stacked))
                steps.append(_record(state_i))
                if int(state_i.generation) >= 1 and callback(int(state_i.generation), state_i):
                    state = State(*(jnp.asarray(a) for a in state_i))
                    stopped = True
                    break
        start += n_active
    steps = [r for r in steps if int(r[0]) >= 1]  # generation 0: the initial population
    if steps:
        generation, hv, n_fronts, spr = (np.asarray(column) for column in zip(*steps))
    else:
        generation = n_fronts = np.zeros(0, np.int32)
        hv = spr = np.zeros(0, dtype)
    x, f, violation = final_front(state)
    return Result(x, f, violation, History(generation, hv, n_fronts, spr), state)
