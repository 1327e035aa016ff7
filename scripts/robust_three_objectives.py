"""A robust three-objective suspension design: comfort, road holding and rattle space, judged
in the worst of several load cases, with a limit on the suspension travel.

The study: the spring k_s and the damper b_s are hardware that must work with the car empty
and laden and at several speeds. NSGA-II searches the (k_s, b_s) box for designs that minimize
three numbers at once, each the worst case (``--statistic max``) over the sprung masses
``--masses`` × the speeds ``--speeds`` × ``--roads`` random roads:

* RMS sprung-mass acceleration z̈_s (m/s², comfort),
* RMS dynamic tyre force F_dyn (N, road holding),
* the peak suspension travel |z_s − z_p| (m, the rattle space the bump stops must allow),

subject to that peak travel staying within ``--travel-limit`` m (default 20 mm: it binds on
these roads, whose peak travel over the box runs from about 9 to 40 mm at K = 3; a real
car's bump stops allow more, and meet rougher roads). The front is then re-simulated
case by case (:func:`qcm_jax.study.evaluate_front`, the host's programs, not the optimizer's),
checked against the feasible non-dominated set of a dense grid of the same box
(:func:`qcm_jax.study.grid_front`) by hypervolume, and one design is picked: the knee, the
front point nearest the ideal one once each objective is scaled to [0, 1] over the front.
f_ns and ξ_s are reported at the nominal (first) sprung mass.

Writes into ``--out`` (default ``out/robust_three_objectives``; files of the same name are
replaced):

* ``pareto.csv``: one row per front design: f_ns (Hz), xi, k_s (N/m), b_s (N·s/m), the three
  objectives, their standard deviations over roads × cases, ``feasible`` (1: the travel
  limit holds when re-simulated) and ``knee`` (1 for the pick);
* ``front.png``: the front's three pairwise projections, each coloured by the third
  objective, over the dense grid's front, the knee starred;
* ``designs.png``: where the front lies in the (k_s, b_s) box;
* ``summary.json``: the problem, the hypervolumes, the knee and its metrics in every case.

Run::

    python scripts/robust_three_objectives.py                # pop 80 × 60 generations
    python scripts/robust_three_objectives.py --quick        # pop 12 × 4, 2 cases, 40 m road
    python scripts/robust_three_objectives.py --masses 250 400 --speeds 20 30 40 \\
        --travel-limit 0.04 --statistic quantile

Road seeds 0 … ``--roads`` − 1 and ``--ga-seed`` make a run repeat exactly.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
from matplotlib.figure import Figure

import qcm_jax as q
from qcm_jax import cases, compilation_cache, criteria, design, files, optimize, plots, study
from qcm_jax.csv_writer import write_csv
from qcm_jax.serialize import write_json

OBJECTIVES = ("acc_rms", "fdyn_rms", "travel_max")
UNITS = {"acc_rms": "m/s²", "fdyn_rms": "N", "travel_max": "m"}


def make_problem(args) -> optimize.DesignProblem:
    """The design problem of ``args``: (k_s, b_s) in a box, three objectives, the travel
    limit, the load cases masses × speeds and the statistic over roads × cases."""
    return optimize.DesignProblem(
        scenario=q.Scenario(road=q.RoadSpec(k=args.road_k, length=args.length)),
        space=design.DesignSpace(variables=(("ks", *args.ks_range), ("bs", *args.bs_range)),
                                 fixed=()),
        objectives=OBJECTIVES,
        constraints=(("travel_max", "<=", args.travel_limit),),
        cases=(("sprung_mass", tuple(args.masses)), ("speed", tuple(args.speeds))),
        n_seeds=args.roads, statistic=args.statistic, quantile=args.quantile)


def knee(f: np.ndarray) -> int:
    """Index of the point of ``f (n, m)`` nearest the ideal point, each column scaled to
    [0, 1] over the points (a column without spread counts as 0)."""
    lo, hi = f.min(0), f.max(0)
    scaled = (f - lo) / np.where(hi > lo, hi - lo, 1.0)
    return int(np.argmin(np.linalg.norm(scaled, axis=1)))


def case_table(problem: optimize.DesignProblem, seeds, x) -> list[dict]:
    """The metrics of one design ``x (d,)`` in each load case: the worst over the roads of
    RMS z̈_s, RMS F_dyn and the peak travel, and whether it is comfortable and safe there
    (25 % of that case's F_stat)."""
    m = optimize.evaluate_points(problem, seeds, np.asarray(x)[None, :])  # (cases, roads, 1)
    rows = []
    for i, case in enumerate(cases.case_grid(problem.cases)):
        sc = cases.case_scenario(problem.scenario, case)
        worst = {name: float(np.max(np.asarray(getattr(m, name))[i, :, 0])) for name in
                 OBJECTIVES}
        rows.append({**case, **worst,
                     "comfortable": bool(worst["acc_rms"] <= criteria.COMFORT_LIMIT),
                     "safe": bool(criteria.is_safe(worst["fdyn_rms"], sc.vehicle.static_load))})
    return rows


def plot_designs(x: np.ndarray, f: np.ndarray, grid_x: np.ndarray, pick: int, space,
                 title: str) -> Figure:
    """The front's (k_s, b_s), coloured by RMS z̈_s, over the dense grid's front."""
    fig = Figure(figsize=(7.2, 5.2), layout="constrained")
    ax = fig.subplots()
    ax.scatter(grid_x[:, 0], grid_x[:, 1], s=10, color="0.75", label="dense grid's front")
    points = ax.scatter(x[:, 0], x[:, 1], c=f[:, 0], s=22, cmap="viridis", label="NSGA-II front")
    fig.colorbar(points, ax=ax, label=plots.objectives.METRIC_LABELS["acc_rms"])
    ax.scatter([x[pick, 0]], [x[pick, 1]], marker="*", s=220, color="#CC79A7", edgecolor="k",
               label="knee", zorder=3)
    (_, k_lo, k_hi), (_, b_lo, b_hi) = space.variables
    ax.set_xlim(k_lo, k_hi)
    ax.set_ylim(b_lo, b_hi)
    ax.set_xlabel("spring stiffness k_s (N/m)")
    ax.set_ylabel("damper coefficient b_s (N·s/m)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    fig.suptitle(f"Pareto designs in the (k_s, b_s) box\n{title}", fontsize=11)
    return fig


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true",
                   help="small sizes for a smoke run (flags given still win)")
    p.add_argument("--out", default="out/robust_three_objectives", help="output folder")
    p.add_argument("--ks-range", type=float, nargs=2, default=[5000.0, 40000.0],
                   metavar=("LO", "HI"), help="k_s box, N/m (5000 40000)")
    p.add_argument("--bs-range", type=float, nargs=2, default=[200.0, 5000.0],
                   metavar=("LO", "HI"), help="b_s box, N·s/m (200 5000)")
    p.add_argument("--masses", type=float, nargs="+", default=[250.0, 300.0, 350.0],
                   help="sprung masses, kg; the first is nominal (250 300 350)")
    p.add_argument("--speeds", type=float, nargs="+", default=[20.0, 30.0],
                   help="speeds, m/s (20 30)")
    p.add_argument("--travel-limit", type=float, default=0.02,
                   help="largest allowed peak travel, m (0.02)")
    p.add_argument("--statistic", choices=cases.STATISTICS, default="max",
                   help="over roads × cases (max)")
    p.add_argument("--quantile", type=float, default=0.9, help="for --statistic quantile")
    p.add_argument("--roads", type=int, default=2, help="road seeds 0 … N−1 (2)")
    p.add_argument("--road-k", type=float, default=3.0, help="eq. 15 road constant K (3)")
    p.add_argument("--length", type=float, default=250.0, help="road length, m (250)")
    p.add_argument("--pop", type=int, default=80, help="NSGA-II population (80)")
    p.add_argument("--generations", type=int, default=60, help="NSGA-II generations (60)")
    p.add_argument("--ga-seed", type=int, default=0, help="NSGA-II seed (0)")
    p.add_argument("--grid", type=int, default=40, help="dense grid points per axis (40)")
    if p.parse_args(argv).quick:  # smaller defaults; flags given still win
        p.set_defaults(pop=12, generations=4, grid=8, length=40.0, masses=[250.0, 350.0],
                       speeds=[20.0])
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    out = files.prepare_out_dir(args.out, force=True)
    problem = make_problem(args)
    seeds = np.arange(args.roads)
    t0 = time.perf_counter()
    result = optimize.optimize(problem, seeds, pop_size=args.pop, n_generations=args.generations,
                               ga_seed=args.ga_seed)
    t_nsga = time.perf_counter() - t0
    x = np.asarray(result.x, np.float64)
    f, sd, stats, _ = study.evaluate_front(problem, seeds, x)  # re-simulated case by case
    ok = optimize.feasible(problem, x, stats)
    grid_x, grid_f, n_grid = study.grid_front(problem, seeds, args.grid, args.grid)
    t_all = time.perf_counter() - t0
    ref = np.concatenate([f, grid_f]).max(0) * 1.1
    hv, hv_grid = study.hypervolume(f[ok], ref), study.hypervolume(grid_f, ref)
    pick = knee(f)
    nominal = args.masses[0]
    cols = design.suspension_columns(x[:, 0], x[:, 1], nominal)
    cols.update({name: f[:, i] for i, name in enumerate(OBJECTIVES)})
    cols.update({f"{name}_sd": sd[:, i] for i, name in enumerate(OBJECTIVES)})
    cols["feasible"] = ok.astype(int)
    cols["knee"] = (np.arange(len(x)) == pick).astype(int)
    write_csv(out / "pareto.csv", cols)
    title = (f"{args.statistic} over m_s = {', '.join(f'{m:g}' for m in args.masses)} kg × "
             f"v = {', '.join(f'{v:g}' for v in args.speeds)} m/s × {args.roads} roads\n"
             f"K = {args.road_k:g}, L = {args.length:g} m, peak travel ≤ {args.travel_limit:g} m")
    fig = plots.plot_objectives(f, OBJECTIVES, reference=(
        f"dense grid {args.grid}×{args.grid}: feasible front", grid_f),
        highlight=("knee", f[pick]), title=title)
    files.save_figure(fig, out / "front.png")
    files.save_figure(plot_designs(x, f, grid_x, pick, problem.space, title),
                      out / "designs.png")
    table = case_table(problem, seeds, x[pick])
    pick_row = {k: float(v[pick]) for k, v in cols.items()}
    write_json(out / "summary.json", {
        "settings": vars(args), "front_size": len(x), "feasible": int(ok.sum()),
        "grid_designs": n_grid, "grid_front_size": len(grid_f),
        "hypervolume": {"reference_point": ref, "front": hv, "grid": hv_grid,
                        "ratio": hv / hv_grid if hv_grid > 0 else None},
        "seconds": {"nsga2": t_nsga, "with_checks": t_all},
        "knee": pick_row, "knee_cases": table})
    print(f"# robust 3-objective front: {len(x)} designs ({int(ok.sum())} feasible) from "
          f"pop {args.pop} × {args.generations} generations in {t_nsga:.1f} s")
    print(f"  {title.replace(chr(10), '; ')}")
    print(f"  hypervolume {hv:.4g} = {hv / hv_grid:.1%} of the {args.grid}×{args.grid} grid's "
          f"front ({len(grid_f)} of {n_grid} designs)" if hv_grid > 0 else
          "  the dense grid has no feasible design")
    print(f"  knee: k_s = {pick_row['k_s']:.0f} N/m, b_s = {pick_row['b_s']:.0f} N·s/m "
          f"(f_ns = {pick_row['f_ns']:.2f} Hz, ξ_s = {pick_row['xi']:.2f} at {nominal:g} kg)")
    print("  its worst road per case:  m_s (kg)  v (m/s)  acc (m/s²)  F_dyn (N)  travel (m)")
    for r in table:
        marks = ", ".join(w for w, flag in (("comfortable", r["comfortable"]),
                                            ("safe", r["safe"])) if flag) or "neither"
        print(f"  {'':24}{r['sprung_mass']:>8g}  {r['speed']:>7g}  {r['acc_rms']:>10.3f}  "
              f"{r['fdyn_rms']:>9.0f}  {r['travel_max']:>10.4f}  {marks}")
    print(f"# wrote {out}/pareto.csv, front.png, designs.png, summary.json")
    return 0


if __name__ == "__main__":
    compilation_cache.enable()  # as the CLI: a second run loads its programs from disk
    sys.exit(main())
