"""Figs. 6–7 of the paper as a dense sweep: RMS sprung-mass acceleration and RMS dynamic tyre
force against the natural frequency f_ns, one curve per damping ratio ξ_s, each the mean over
many random roads with its 5–95 % band.

The study: the paper sweeps f_ns from 0 to 10 Hz at ξ_s = 0.1, 0.3, 0.5, 0.7 and 0.9 on one
road (K = 2, v = 30 m/s, L = 250 m). Here every design is driven over ``--seeds`` roads, so the
curves come with their spread, and the summary says, per ξ_s, which f_ns are both comfortable
(mean RMS z̈_s ≤ 0.315 m/s², ISO 2631) and safe (mean RMS F_dyn ≤ 25 % of F_stat, 625 N for
the paper's car, eq. 19).

Writes into ``--out`` (default ``out/figs67_sweep``; files of the same name are replaced):

* ``sweep.csv``: one row per (f_ns, ξ_s): k_s, b_s, and mean/std/p05/p50/p95 over the roads of
  RMS z̈_s (m/s²), RMS F_dyn (N) and RMS travel (m) (:func:`qcm_jax.sweep.summary_columns`);
* ``fig6_acc_vs_fn.png``, ``fig7_fdyn_vs_fn.png``: the paper's figures with the band;
* ``design_maps.png``: comfort and safety over the (f_ns, ξ_s) plane (grids of ≥ 5 × 5 only);
* ``summary.json``: the settings and, per ξ_s, the comfortable-and-safe f_ns range.

Run::

    python scripts/figs67_sweep.py                 # 201 f_ns × 5 ξ_s × 32 roads
    python scripts/figs67_sweep.py --quick         # 12 × 3 × 4 on a 60 m road, seconds
    python scripts/figs67_sweep.py --xi 0.2 0.25 0.3 --fn-max 3 --speed 40 --road-k 3

Road seeds are ``--seed`` … ``--seed + --seeds − 1``: the same roads every run, and the same as
``qcm-jax sweep --seed S --seeds N`` sees.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

import qcm_jax as q
from qcm_jax import compilation_cache, criteria, files, plots
from qcm_jax.serialize import write_json
from qcm_jax.csv_writer import write_csv
from qcm_jax.sweep import summarize, summary_columns


def run_sweep(args) -> q.SweepResult:
    """The sweep of the paper's scenario with the road and speed of ``args``."""
    scenario = q.Scenario(road=q.RoadSpec(k=args.road_k, length=args.length), speed=args.speed)
    fn = np.linspace(args.fn_min, args.fn_max, args.n_fn)
    seeds = np.arange(args.seed, args.seed + args.seeds)
    return q.run_sweep(scenario, fn, np.asarray(args.xi, np.float64), seeds)


def _span(fn: np.ndarray, ok: np.ndarray) -> list | None:
    """[lowest, highest] f_ns (Hz) of the grid where ``ok``; None where it holds nowhere."""
    return [float(fn[ok].min()), float(fn[ok].max())] if ok.any() else None


def criteria_ranges(result: q.SweepResult) -> list[dict]:
    """Per ξ_s, from the seed means: the f_ns (Hz) of the grid that are comfortable (RMS z̈_s
    ≤ 0.315 m/s²), safe (RMS F_dyn ≤ 25 % of F_stat) and both, each as [lowest, highest], and
    the f_ns of the least RMS F_dyn (the best road holding) with that force (N)."""
    acc = summarize(result.values["acc_rms"][0, 0], axis=0)["mean"]  # (n_fn, n_xi)
    fdyn = summarize(result.values["fdyn_rms"][0, 0], axis=0)["mean"]
    comfortable = acc <= criteria.COMFORT_LIMIT
    safe = criteria.is_safe(fdyn, result.static_force)
    fn = result.coords["f_ns"]
    rows = []
    for j, xi in enumerate(result.coords["xi"]):
        best = int(np.nanargmin(fdyn[:, j]))
        rows.append({"xi": float(xi), "comfortable_fn_hz": _span(fn, comfortable[:, j]),
                     "safe_fn_hz": _span(fn, safe[:, j]),
                     "both_fn_hz": _span(fn, comfortable[:, j] & safe[:, j]),
                     "n_both": int((comfortable[:, j] & safe[:, j]).sum()),
                     "least_fdyn_fn_hz": float(fn[best]),
                     "least_fdyn_rms_n": float(fdyn[best, j])})
    return rows


def plot_sweep(result: q.SweepResult, out, length: float) -> list:
    """Save the sweep's figures (Figs. 6–7, the design maps where the grid allows); their
    paths."""
    saved = []
    for name, fig in plots.sweep_figures(
            result, road_length=length, fdyn_limit=criteria.safety_limit(result.static_force)):
        saved.append(files.save_figure(fig, out / name))
    return saved


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true",
                   help="small sizes for a smoke run (flags given still win)")
    p.add_argument("--out", default="out/figs67_sweep", help="output folder")
    p.add_argument("--fn-min", type=float, default=0.0, help="lowest f_ns, Hz (0)")
    p.add_argument("--fn-max", type=float, default=10.0, help="highest f_ns, Hz (10)")
    p.add_argument("--n-fn", type=int, default=201, help="f_ns values (201)")
    p.add_argument("--xi", type=float, nargs="+", default=[0.1, 0.3, 0.5, 0.7, 0.9],
                   help="damping ratios ξ_s (0.1 0.3 0.5 0.7 0.9)")
    p.add_argument("--seeds", type=int, default=32, help="road seeds per design (32)")
    p.add_argument("--seed", type=int, default=0, help="first road seed (0)")
    p.add_argument("--speed", type=float, default=30.0, help="speed, m/s (30)")
    p.add_argument("--road-k", type=float, default=2.0, help="eq. 15 road constant K (2)")
    p.add_argument("--length", type=float, default=250.0, help="road length, m (250)")
    if p.parse_args(argv).quick:  # smaller defaults; flags given still win
        p.set_defaults(fn_min=0.5, fn_max=6.0, n_fn=12, xi=[0.1, 0.3, 0.7], seeds=4,
                       length=60.0)
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    out = files.prepare_out_dir(args.out, force=True)
    t0 = time.perf_counter()
    result = run_sweep(args)
    seconds = time.perf_counter() - t0
    write_csv(out / "sweep.csv", summary_columns(result))
    figures = plot_sweep(result, out, args.length)
    ranges = criteria_ranges(result)
    n_sim = int(np.prod(result.shape))
    failed = int((result.status != 0).sum())
    summary = {"settings": vars(args),
               "simulations": n_sim, "failed": failed, "seconds": seconds,
               "comfort_limit_m_s2": criteria.COMFORT_LIMIT,
               "safety_limit_n": criteria.safety_limit(result.static_force),
               "per_xi": ranges}
    write_json(out / "summary.json", summary)
    print(f"# Figs. 6-7 sweep: {n_sim:,} simulations ({failed} failed) in {seconds:.1f} s; "
          f"K = {args.road_k:g}, v = {args.speed:g} m/s, L = {args.length:g} m, "
          f"{args.seeds} roads")
    print(f"  {'xi':<5} {'comfortable f_ns':<18} {'safe f_ns':<18} {'both (Hz)':<18} "
          "least F_dyn")

    def text(span):
        return "none" if span is None else f"{span[0]:.2f} … {span[1]:.2f}"

    for r in ranges:
        print(f"  {r['xi']:<5g} {text(r['comfortable_fn_hz']):<18} {text(r['safe_fn_hz']):<18} "
              f"{text(r['both_fn_hz']):<18} {r['least_fdyn_rms_n']:.0f} N at "
              f"{r['least_fdyn_fn_hz']:.2f} Hz")
    print(f"# wrote {out}/sweep.csv, summary.json and {len(figures)} figures")
    return 0


if __name__ == "__main__":
    compilation_cache.enable()  # as the CLI: a second run loads its programs from disk
    sys.exit(main())
