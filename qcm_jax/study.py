"""The paper's studies end to end: the optimization with its outputs, and ``reproduce``.

This is where the pieces meet: settings → problem → NSGA-II (checkpointed, resumable) →
gradient polish → severe conditions (Table 5) → files and figures. Everything is computed
first and written last, atomically, so an interrupted run leaves its last checkpoint and
nothing that looks finished.
"""

from __future__ import annotations

import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import NamedTuple

import numpy as np

from qcm_jax import cases as cases_lib
from qcm_jax import criteria, files, nsga2, scenario as sc_lib, selection, serialize, tables
from qcm_jax.checkpoints import load_checkpoint, save_checkpoint
from qcm_jax.csv_writer import write_csv
from qcm_jax.metadata import run_meta
from qcm_jax.design import DesignSpace, hardware, parse_vary, suspension_columns
from qcm_jax.errors import InputError
from qcm_jax.figure_writer import FigureWriter
from qcm_jax.simulate import kernel_name
from qcm_jax.optimize import (
    METRICS,
    DesignProblem,
    evaluate_points,
    feasible,
    nominal_vehicle,
    nondominated,
    optimize,
    parse_constraint,
    pareto_polish,
    point_statistics,
)

__all__ = ["problem_from_settings", "runs_one_road", "run_nsga", "reference_grid", "grid_front",
           "optimize_study", "hypervolume"]

CHECKPOINT = "checkpoint.npz"
CHECKPOINT_ONE_ROAD = "checkpoint_one_road.npz"


def space_from_settings(settings: dict) -> DesignSpace:
    """The design variables of ``settings``: ``optimize.vary`` (``NAME=LO:HI`` each), or the
    paper's (f_ns, ξ_s) box from ``optimize.fn_min`` … ``xi_max``; the suspension values left
    fixed come from the ``design`` section (one value each)."""
    o, d = settings["optimize"], settings["design"]
    if o["vary"]:
        variables = tuple(parse_vary(v) for v in o["vary"])
    else:
        for name in ("fn", "xi"):
            if o[f"{name}_min"] >= o[f"{name}_max"]:
                raise ValueError(f"{name}_min = {o[f'{name}_min']:g} must be below "
                                 f"{name}_max = {o[f'{name}_max']:g}")
        variables = (("fn", o["fn_min"], o["fn_max"]), ("xi", o["xi_min"], o["xi_max"]))
    names = [v[0] for v in variables]
    fixed = []
    for part, spellings in (("stiffness", ("ks", "fn")), ("damping", ("bs", "xi"))):
        if any(n in names for n in spellings):
            continue
        for key in spellings:  # k_s / b_s, when given, beat the f_ns / ξ_s defaults
            if d[key]:
                if len(d[key]) != 1:
                    raise ValueError(f"{key} = {d[key]}: the fixed suspension {part} of an "
                                     "optimization takes one value")
                fixed.append((key, float(d[key][0])))
                break
    return DesignSpace(variables=variables, fixed=tuple(fixed))


def problem_from_settings(settings: dict, *, n_seeds: int | None = None) -> DesignProblem:
    """The :class:`~qcm_jax.optimize.DesignProblem` that ``settings`` describe."""
    o, s = settings["optimize"], settings["simulation"]
    return DesignProblem(
        scenario=sc_lib.build_scenario(settings),
        space=space_from_settings(settings),
        objectives=tuple(o["objectives"]),
        constraints=tuple(parse_constraint(c) for c in o["constraints"]),
        cases=tuple(cases_lib.parse_load(c) for c in o["load"]),
        n_seeds=s["seeds"] if n_seeds is None else n_seeds,
        statistic=o["statistic"],
        quantile=o["quantile"],
        constrained=o["constrained"],
        method=s["method"],
        dtype="float64" if s["x64"] else "float32",
    )


def hypervolume(f, ref) -> float:
    """Exact hypervolume of the points ``f (n, m)`` against ``ref (m,)``, in the product of
    the objectives' units (:func:`qcm_jax.nsga2.hypervolume`; an empty set has 0)."""
    f = np.asarray(f, np.float64)
    if f.size == 0:
        return 0.0
    return float(nsga2.hypervolume(f, np.asarray(ref, np.float64)))


def evaluate_front(problem: DesignProblem, seeds, x):
    """Design points ``x (n, d)`` by :func:`simulate` in every load case.

    Returns:
        ``(f (n, m), sd (n, m), stats, sds)``: the objectives' statistics and their standard
        deviations over roads × cases, and both for every metric (``{metric: (n,)}``).
    """
    m = evaluate_points(problem, seeds, x)
    stats = point_statistics(problem, m)
    sds = {name: np.asarray(getattr(m, name), np.float64).reshape(-1, len(x)).std(0)
           for name in METRICS}
    stats = {k: np.asarray(v, np.float64) for k, v in stats.items()}
    f = np.stack([stats[k] for k in problem.objectives], -1)
    sd = np.stack([sds[k] for k in problem.objectives], -1)
    return f, sd, stats, sds


def runs_one_road(settings: dict, *, figures: bool) -> bool:
    """Whether :func:`optimize_study` also optimizes the paper's one-road problem: with several
    roads, when Fig. 8 of the two paper objectives is drawn, its only use."""
    return (settings["simulation"]["seeds"] > 1 and figures
            and tuple(settings["optimize"]["objectives"]) == ("acc_rms", "fdyn_rms"))


def run_nsga(problem, seeds, *, pop_size, n_generations, ga_seed, checkpoint: Path | None,
             checkpoint_every: int, resume: bool, meta: dict, on_generation=None,
             layout: int = 1):
    """NSGA-II with atomic checkpoints; resumes from ``checkpoint`` when asked and present.
    ``layout``: see :func:`qcm_jax.optimize.optimize`.

    Returns:
        ``(result, history)`` where history holds every generation of the whole run
        (``generation, hypervolume, n_fronts, spread`` arrays), resumed part included.
    """
    state = None
    past = {k: np.zeros(0) for k in ("generation", "hypervolume", "n_fronts", "spread")}
    if resume and checkpoint is not None and checkpoint.exists():
        arrays, saved = load_checkpoint(checkpoint)
        if saved.get("problem") != meta["problem"]:
            raise InputError(f"--resume {checkpoint.parent}: the checkpoint is of another "
                             "problem (settings differ)")
        state = nsga2.state_from_arrays({k: v for k, v in arrays.items()
                                         if not k.startswith("history_")})
        past = {k: arrays[f"history_{k}"] for k in past}
    records = {k: list(v) for k, v in past.items()}

    def callback(generation, st):
        records["generation"].append(int(st.generation))
        records["hypervolume"].append(float(st.hypervolume))
        records["n_fronts"].append(int(st.n_fronts))
        records["spread"].append(float(st.spread))
        if checkpoint is not None and (generation % checkpoint_every == 0
                                       or generation == n_generations):
            arrays = nsga2.state_to_arrays(st)
            arrays.update({f"history_{k}": np.asarray(v) for k, v in records.items()})
            save_checkpoint(checkpoint, arrays, {**meta, "generation": int(generation)})
        if on_generation is not None:
            on_generation(1)
        return False

    result = optimize(problem, seeds, pop_size=pop_size, n_generations=n_generations,
                      ga_seed=ga_seed, callback=callback, state=state, layout=layout)
    history = {k: np.asarray(v) for k, v in records.items()}
    return result, history


class Ahead(NamedTuple):
    """Work of a study started before :func:`optimize_study` runs (:func:`start_ahead`)."""

    nsga: threading.Thread  # compiling NSGA-II's generation (its result dropped)
    grid: Future | None  # the reference grid's front, :func:`grid_front`'s result


def start_ahead(settings: dict, grid=None) -> Ahead:
    """Start the parts of the study that depend on its settings alone, on threads of their own.

    One thread runs the study's NSGA-II (the same problem, population and layout as
    :func:`optimize_study`'s) for one generation and forgets the result: what stays is the
    compiled program, in memory (and in the compilation cache where one is on), which
    :func:`optimize_study` then finds. Another simulates the reference grid ``grid = (n_fn,
    n_xi)`` (None: none). XLA compiles and simulates without holding the interpreter, so a
    caller with other work first (``reproduce``: roads, the sweep, figures) does it meanwhile.
    Pass the result to :func:`optimize_study` (``ahead=``), which waits for each part where it
    needs it.
    """
    problem, seeds = problem_from_settings(settings), sc_lib.road_seeds(settings)

    def run():
        o = settings["optimize"]
        try:  # optimize_study's own call, for one generation and without files
            run_nsga(problem, seeds, pop_size=o["pop"], n_generations=1, ga_seed=o["ga_seed"],
                     checkpoint=None, checkpoint_every=1, resume=False, meta={},
                     layout=len(seeds))
        except Exception:  # noqa: BLE001 - the study's own run reports whatever this was
            pass

    thread = threading.Thread(target=run, name="qcm_jax-nsga2-ahead", daemon=True)
    thread.start()
    return Ahead(thread, None if grid is None else _in_background(grid_front, problem, seeds,
                                                                  *grid))


def _in_background(function, *args) -> Future:
    """``function(*args)`` on a thread of its own; its result (or error) from the future."""
    pool = ThreadPoolExecutor(1, f"qcm_jax-{function.__name__}")
    future = pool.submit(function, *args)
    pool.shutdown(wait=False)  # the thread ends with its one job
    return future


def reference_grid(settings: dict):
    """``(n_fn, n_xi)`` of the study's reference grid sweep, or None when the settings ask for
    none (fewer than 2 points along an axis)."""
    o = settings["optimize"]
    return (o["grid_fn"], o["grid_xi"]) if min(o["grid_fn"], o["grid_xi"]) >= 2 else None


def grid_points(problem: DesignProblem, n_fn: int = 300, n_xi: int = 160) -> np.ndarray:
    """A dense grid over the problem's box, ``(N, d)``: ``n_fn × n_xi`` points for two
    variables (the first varying slowest), about as many for any other number of them."""
    space = problem.space
    d = len(space.names)
    counts = [n_fn, n_xi] if d == 2 else [max(2, int(round((n_fn * n_xi) ** (1 / d))))] * d
    axes = [np.linspace(lo, hi, n) for (_, lo, hi), n in zip(space.variables, counts)]
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.stack([g.ravel() for g in mesh], -1)


def grid_front(problem: DesignProblem, seeds, n_fn: int = 300, n_xi: int = 160):
    """Feasible non-dominated subset of a dense grid of the same problem:
    ``(x, f, n_designs)`` sorted by the first objective."""
    x = grid_points(problem, n_fn, n_xi)
    f, _, stats, _ = evaluate_front(problem, seeds, x)
    ok = feasible(problem, x, stats)
    x, f = x[ok], f[ok]
    mask = nondominated(f)
    order = np.argsort(f[mask, 0], kind="stable")
    return x[mask][order], f[mask][order], len(ok)


def _front_columns(problem, x, stats, sds, polished):
    """pareto.csv: the varied vehicle parameters, the suspension (f_ns, ξ_s at the nominal
    sprung mass, k_s, b_s), every metric an objective or constraint names (acc_rms and
    fdyn_rms always), the paper's criteria and the standard deviations."""
    vehicle = nominal_vehicle(problem, x)
    k_s, b_s = hardware(problem.space, x, vehicle.sprung_mass)
    cols = suspension_columns(k_s, b_s, vehicle.sprung_mass)
    for name in problem.space.names:
        if name in vehicle._fields:
            cols[name] = np.asarray(getattr(vehicle, name), np.float64)
    named = set(problem.objectives) | {c[0] for c in problem.constraints} | \
        {"acc_rms", "fdyn_rms"}
    shown = [m for m in METRICS if m in named]
    cols.update({m: stats[m] for m in shown})
    static = np.asarray(vehicle.static_load, np.float64)
    cols["safety_margin"] = 1.0 - stats["fdyn_rms"] / static
    cols["comfort"] = criteria.comfort_label(stats["acc_rms"])
    cols.update({f"{m}_sd": sds[m] for m in shown})
    cols["polished"] = polished
    return cols


def optimize_study(settings: dict, out: Path | None, *, resume: bool = False, grid=(300, 160),
                   figures: bool = True, polish: bool | None = None, progress=None,
                   command=None, figure_writer=None,
                   ahead: Ahead | None = None) -> dict:
    """The ``qcm-jax optimize`` run: Pareto set, history, Fig. 8, Table 5; returns a summary.

    Args:
        settings: validated settings (:mod:`qcm_jax.scenario`).
        out: output folder (already prepared), or None to write nothing.
        resume: continue from the checkpoints in ``out``.
        grid: (n_fn, n_xi) of the reference grid sweep, or None to skip it.
        progress: optional ``callback(n)`` called per generation.
        figure_writer: a :class:`qcm_jax.figure_writer.FigureWriter` to draw the figures on
            (the caller closes it), or None to draw them before returning.
        ahead: what :func:`start_ahead` started (its grid is this run's, ``grid`` ignored).
    """
    t_start = time.perf_counter()
    o = settings["optimize"]
    seeds = sc_lib.road_seeds(settings)
    problem = problem_from_settings(settings)
    polish = o["polish"] if polish is None else polish
    meta = run_meta(settings, seeds=seeds.tolist(), command=command,
                    kernel=kernel_name(problem.method))
    meta["command_name"] = "optimize"
    meta["problem"] = repr(problem) + f" seeds={seeds.tolist()} pop={o['pop']} " \
        f"ga_seed={o['ga_seed']} version={meta.get('qcm_jax_version')}"
    runs = [("main", problem, seeds, CHECKPOINT)]
    if runs_one_road(settings, figures=figures):  # also the paper's one-road front, for Fig. 8
        one = problem._replace(n_seeds=1)
        runs.append(("one_road", one, seeds[:1], CHECKPOINT_ONE_ROAD))
    fronts = {}
    # The reference grid does not depend on NSGA-II, which keeps about one core busy: the
    # grid's simulations run beside it.
    if ahead is not None:
        grid_job = ahead.grid
        ahead.nsga.join()
    else:
        grid_job = None if grid is None else _in_background(grid_front, problem, seeds, *grid)
    for name, prob, sd_seeds, ckpt in runs:
        part_meta = {**meta, "problem": meta["problem"] + f" run={name}"}
        result, history = run_nsga(
            prob, sd_seeds, pop_size=o["pop"], n_generations=o["generations"],
            ga_seed=o["ga_seed"], checkpoint=None if out is None else out / ckpt,
            checkpoint_every=o["checkpoint_every"], resume=resume, meta=part_meta,
            on_generation=progress, layout=len(seeds),  # one NSGA-II program for both runs
        )
        x = np.asarray(result.x, np.float64)
        f, sd, stats, sds = evaluate_front(prob, sd_seeds, x)
        fronts[name] = dict(x=x, f=f, sd=sd, stats=stats, sds=sds, history=history,
                            problem=prob, seeds=sd_seeds)
    main = fronts["main"]
    x, f, stats, sds = main["x"], main["f"], main["stats"], main["sds"]
    polished = np.zeros(len(x), bool)
    hv_info = {}
    ref_grid = gf = None
    if grid_job is not None:
        _, gf, n_grid = grid_job.result()
        if len(gf):
            ref_grid = gf.max(axis=0) * 1.1
            hv_info.update(grid_designs=int(n_grid), grid_front_points=int(len(gf)),
                           hv_grid=hypervolume(gf, ref_grid))
    ref = ref_grid if ref_grid is not None else f.max(axis=0) * 1.1
    hv_info["hv_nsga2"] = hypervolume(f, ref)
    if polish and len(problem.objectives) == 2:
        x2, _, moved = pareto_polish(problem, seeds, x, f)
        f2, _, stats2, sds2 = evaluate_front(problem, seeds, x2)
        # keep a move only if, re-evaluated exactly as the rest, it still dominates
        keep = moved & (f2 <= f).all(1) & (f2 < f).any(1) & feasible(problem, x2, stats2)
        x, f = np.where(keep[:, None], x2, x), np.where(keep[:, None], f2, f)
        stats = {k: np.where(keep, stats2[k], v) for k, v in stats.items()}
        sds = {k: np.where(keep, sds2[k], v) for k, v in sds.items()}
        polished = keep
        hv_info["hv_polished"] = hypervolume(f, ref)
        hv_info["polished_points"] = int(keep.sum())
    mask = nondominated(f)
    order = np.flatnonzero(mask)[np.argsort(f[mask, 0], kind="stable")]
    x, f, polished = x[order], f[order], polished[order]
    stats = {k: v[order] for k, v in stats.items()}
    sds = {k: v[order] for k, v in sds.items()}
    hv_info["hv_final"] = hypervolume(f, ref)
    hv_info["ref_point"] = [float(r) for r in ref]
    if "hv_grid" in hv_info:
        hv_info["hv_ratio_to_grid"] = hv_info["hv_final"] / hv_info["hv_grid"]
    pareto = _front_columns(problem, x, stats, sds, polished)

    # Table 5: the front's hardware under the paper's severe conditions, at the nominal case.
    base = cases_lib.case_scenario(problem.scenario, cases_lib.case_grid(problem.cases)[0])
    vehicle = nominal_vehicle(problem, x)
    own = vehicle if any(np.ndim(v) for v in vehicle) else None
    evals = selection.evaluate_conditions(base, pareto["k_s"], pareto["b_s"], seeds,
                                          method=problem.method, dtype=np.dtype(problem.dtype),
                                          vehicle=own)
    t5, best, rule = selection.table5_columns(pareto["f_ns"], pareto["xi"], pareto["k_s"],
                                              pareto["b_s"], evals, vehicle.static_load)
    recommended = {k: float(pareto[k][best]) for k in ("f_ns", "xi", "k_s", "b_s")}
    recommended.update({k: float(pareto[k][best]) for k in problem.space.names
                        if k in vehicle._fields})
    summary = {
        "front_points": int(len(x)), "recommended": recommended, "rule": rule,
        "hypervolume": hv_info, "seconds": time.perf_counter() - t_start,
        "recommended_row": int(best) + 1, "objectives": list(problem.objectives),
    }
    if out is not None:
        history = main["history"]
        write_csv(out / "pareto.csv", pareto)
        write_csv(out / "history.csv", history)
        write_csv(out / "table5.csv", t5)
        files.atomic_write_text(out / "table5.md", _table5_markdown(t5, best, rule, base))
        if figures:
            writer = FigureWriter(background=False) if figure_writer is None else figure_writer
            if tuple(problem.objectives) == ("acc_rms", "fdyn_rms"):
                writer.submit(_pareto_figure, out, fronts, f, gf, recommended, settings, best,
                              criteria.safety_limit(base.vehicle.static_load))
            else:
                writer.submit(_objectives_figure, out, problem, f, gf, best, settings,
                              main["history"])
        meta_out = {**meta, "summary": summary}
        serialize.write_json(out / "run.json", meta_out)
        serialize.write_json(out / "meta.json", meta)
    summary["pareto"] = pareto
    summary["table5"] = t5
    summary["fronts"] = fronts
    return summary


def _pareto_figure(out, fronts, f, gf, recommended, settings, best, fdyn_limit):
    from qcm_jax import plots

    seeds = fronts["main"]["seeds"]
    s = settings["simulation"]
    title = (f"K = {settings['road']['k']:g}, v = {s['speed']:g} m/s, "
             f"L = {settings['road']['length']:g} m, pop {settings['optimize']['pop']}, "
             f"{settings['optimize']['generations']} generations")
    label = ("NSGA-II front (one road)" if len(seeds) == 1
             else f"robust front ({settings['optimize']['statistic']} over {len(seeds)} roads)")
    curves = [(label, f[:, 0], f[:, 1])]
    if "one_road" in fronts:
        o = fronts["one_road"]
        curves.append((f"one-road front (seed {int(o['seeds'][0])})", o["f"][:, 0], o["f"][:, 1]))
    o = settings["optimize"]
    reference = None if gf is None else (
        f"front of a {o['grid_fn']} × {o['grid_xi']} grid sweep", gf[:, 0], gf[:, 1])
    highlight = (f"recommended: f_ns = {recommended['f_ns']:.2f} Hz, ξ_s = {recommended['xi']:.2f}",
                 f[best, 0], f[best, 1])
    fig = plots.plot_pareto(curves, reference=reference, highlight=highlight,
                            title=title, fdyn_limit=fdyn_limit)
    files.save_figure(fig, out / "fig8_pareto.png")
    _history_figure(out, fronts["main"]["history"], title)


def _history_figure(out, h, title):
    from qcm_jax import plots

    if len(h["generation"]):
        fig = plots.plot_history(h["generation"], h["hypervolume"], h["n_fronts"],
                                 title=f"NSGA-II convergence: {title}")
        files.save_figure(fig, out / "history.png")


def _objectives_figure(out, problem, f, gf, best, settings, history):
    from qcm_jax import plots

    o = settings["optimize"]
    cases = f", {len(cases_lib.case_grid(problem.cases))} load cases" if problem.cases else ""
    title = (f"{o['statistic']} over {problem.n_seeds} road(s){cases}; pop {o['pop']}, "
             f"{o['generations']} generations")
    reference = None if gf is None or not len(gf) else ("dense grid's front", gf)
    fig = plots.plot_objectives(f, problem.objectives, reference=reference,
                                highlight=("recommended (Table 5 rule)", f[best]), title=title)
    files.save_figure(fig, out / "fig8_pareto.png")
    _history_figure(out, history, title)


def _table5_markdown(t5, best, rule, base) -> str:
    names = ["n", "f_ns", "xi", "k_s", "b_s"]
    heads = ["n", "f_ns (Hz)", "ξ_s", "k_s (N/m)", "b_s (N·s/m)"]
    cols = dict(t5)
    for cond, _, _ in selection.CONDITIONS:
        cols[f"acc_txt_{cond}"] = [f"{a:.3f}{m}" for a, m in zip(t5[f"acc_{cond}"],
                                                                    t5[f"comfort_{cond}"])]
        cols[f"fdyn_txt_{cond}"] = [f"{v:.1f}{m}" for v, m in zip(t5[f"fdyn_{cond}"],
                                                                    t5[f"unsafe_{cond}"])]
        names += [f"acc_txt_{cond}", f"fdyn_txt_{cond}"]
        text = selection.CONDITION_TEXT[cond]
        heads += [f"z̈_s {text} (m/s²)", f"F_dyn {text} (N)"]
    names += ["rank"]
    heads += ["rank"]
    return (
        "# Table 5: the Pareto set under severe conditions\n\n"
        f"Normal condition: K = {base.road.k:g}, v = {base.speed:g} m/s. Comfort marks as the "
        "paper: none < 0.315, * < 0.63, ** < 0.8, *** < 1.25 m/s²; F_dyn marked * above "
        f"{criteria.safety_limit(base.vehicle.static_load):g} N.\n\n"
        + tables.markdown_table(cols, names, heads, {"f_ns": ".3f", "xi": ".3f", "k_s": ".0f",
                                                     "b_s": ".0f"})
        + f"\n**Recommended:** row {best + 1} — f_ns = {t5['f_ns'][best]:.3f} Hz, "
        f"ξ_s = {t5['xi'][best]:.3f}, k_s = {t5['k_s'][best]:.0f} N/m, "
        f"b_s = {t5['b_s'][best]:.0f} N·s/m.\n\nRule: {rule}.\n"
    )
