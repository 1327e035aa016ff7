"""Monte Carlo over road phases: one suspension driven over thousands of random roads of the
same roughness, and the distribution of its RMS values.

The study: eq. 15 fixes a road's spectrum but not its phases, so one road (the paper's) gives
one draw of each RMS value. Driving the design over ``--roads`` roads (seeds ``--seed`` …) shows
how much a single road's answer can differ from the expected one: the histograms of RMS z̈_s
and RMS F_dyn with the comfort limit (0.315 m/s², ISO 2631) and the safety limit (25 % of
F_stat, 625 N for the paper's car, eq. 19), their mean, 5 %, 50 % and 95 % quantiles, the
Monte Carlo standard error of the mean, and the probability that a road is uncomfortable or
unsafe. The default design is the paper's recommendation (f_ns = 1 Hz, ξ_s = 0.2).

What to expect: over one whole period of an eq. 15 road the mean square of a linear response
does not depend on the phases (each harmonic adds |H|²A²/2, Parseval), so with ``--transient
discard`` (the steady state) the RMS values hardly vary from road to road and only the peaks
do. The spread of the paper's setting (``include``: measured from rest at t = 0) comes from
the start, where the car meets a random road height at rest.

Writes into ``--out`` (default ``out/monte_carlo_roads``; files of the same name are
replaced):

* ``roads.csv``: one row per road: seed, acc_rms (m/s²), fdyn_rms (N), travel_rms (m),
  fdyn_max (N), travel_max (m), liftoff_fraction, status (0 = ok);
* ``histograms.png``: the distributions of RMS z̈_s and RMS F_dyn with their limits, and of
  the peak travel, each with its mean, median and 5–95 % range;
* ``summary.json``: the settings, the design (f_ns, ξ_s, k_s, b_s) and each metric's statistics.

Run::

    python scripts/monte_carlo_roads.py                  # 20,000 roads of 250 m
    python scripts/monte_carlo_roads.py --quick          # 256 roads of 60 m, seconds
    python scripts/monte_carlo_roads.py --fn 1.5 --xi 0.3 --road-k 3 --speed 40
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
from matplotlib.figure import Figure

import qcm_jax as q
from qcm_jax import compilation_cache, criteria, files
from qcm_jax.csv_writer import write_csv
from qcm_jax.serialize import write_json

METRICS = ("acc_rms", "fdyn_rms", "travel_rms", "fdyn_max", "travel_max", "liftoff_fraction")
QUANTILES = (0.05, 0.5, 0.95)


def run_monte_carlo(scenario: q.Scenario, k_s: float, b_s: float, seeds) -> dict:
    """``{metric: (n_roads,)}`` of one design over the roads ``seeds``, and ``status``."""
    m = q.simulate(scenario, [k_s], [b_s], seeds)
    values = {name: np.asarray(getattr(m, name), np.float64)[:, 0] for name in METRICS}
    values["status"] = np.asarray(m.status)[:, 0]
    return values


def statistics(values: np.ndarray, limit: float | None = None) -> dict:
    """Mean, standard deviation, standard error of the mean, quantiles and (given a limit)
    the fraction of roads above it, over the finite values."""
    v = values[np.isfinite(values)]
    out = {"mean": float(v.mean()), "std": float(v.std(ddof=1)),
           "sem": float(v.std(ddof=1) / np.sqrt(v.size))}
    out.update({f"p{round(100 * p):02d}": float(np.quantile(v, p)) for p in QUANTILES})
    if limit is not None:
        out["limit"] = float(limit)
        out["fraction_above_limit"] = float((v > limit).mean())
    return out


PANELS = (  # metric, axis label, the limit's name and unit (limits come from the scenario)
    ("acc_rms", "RMS sprung-mass acceleration z̈_s (m/s²)", "comfort limit", "m/s²"),
    ("fdyn_rms", "RMS dynamic tyre force F_dyn (N)", "safety limit", "N"),
    ("travel_max", "peak suspension travel |z_s − z_p| (m)", None, "m"),
)


def plot_histograms(values: dict, limits: dict, title: str) -> Figure:
    """Histograms over the roads of RMS z̈_s and RMS F_dyn, with their limits, and of the peak
    suspension travel (the rattle space the roads need); the mean, median and 5–95 % range on
    each."""
    fig = Figure(figsize=(16.0, 4.8), layout="constrained")
    for ax, (name, xlabel, limit_name, unit) in zip(fig.subplots(1, len(PANELS)), PANELS):
        v = values[name][np.isfinite(values[name])]
        ax.hist(v, bins=min(80, max(10, v.size // 25)), color="#0072B2", alpha=0.75)
        lo, mid, hi = np.quantile(v, QUANTILES)
        ax.axvline(v.mean(), color="k", lw=1.6, label=f"mean {v.mean():.4g} {unit}")
        ax.axvline(mid, color="k", lw=1.0, ls="--", label=f"median {mid:.4g} {unit}")
        ax.axvspan(lo, hi, color="0.6", alpha=0.2, label=f"5–95 %: {lo:.4g} … {hi:.4g} {unit}")
        if limit_name is not None:
            limit = limits[name]
            ax.axvline(limit, color="#D55E00", lw=2.0, label=f"{limit_name} {limit:g} {unit} "
                       f"({100 * (v > limit).mean():.1f} % of roads above)")
        ax.set_xlabel(xlabel)
        ax.set_ylabel(f"roads (of {v.size:,})")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    fig.suptitle(f"Distribution over road phases (Monte Carlo)\n{title}", fontsize=11)
    return fig


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true",
                   help="small sizes for a smoke run (flags given still win)")
    p.add_argument("--out", default="out/monte_carlo_roads", help="output folder")
    p.add_argument("--fn", type=float, default=1.0, help="natural frequency f_ns, Hz (1)")
    p.add_argument("--xi", type=float, default=0.2, help="damping ratio ξ_s (0.2)")
    p.add_argument("--roads", type=int, default=20_000, help="number of roads (20000)")
    p.add_argument("--seed", type=int, default=0, help="first road seed (0)")
    p.add_argument("--speed", type=float, default=30.0, help="speed, m/s (30)")
    p.add_argument("--road-k", type=float, default=2.0, help="eq. 15 road constant K (2)")
    p.add_argument("--length", type=float, default=250.0, help="road length, m (250)")
    p.add_argument("--transient", choices=("include", "discard"), default="include",
                   help="include: measured from rest at t = 0 (the paper); discard: the first "
                        "--settle-time s are driven but not measured (steady state)")
    p.add_argument("--settle-time", type=float, default=2.0, help="lead-in, s (2)")
    p.add_argument("--sprung-mass", type=float, default=250.0, help="m_s, kg (250)")
    if p.parse_args(argv).quick:  # smaller defaults; flags given still win
        p.set_defaults(roads=256, length=60.0)
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    out = files.prepare_out_dir(args.out, force=True)
    vehicle = q.Vehicle(sprung_mass=args.sprung_mass)
    scenario = q.Scenario(vehicle=vehicle, road=q.RoadSpec(k=args.road_k, length=args.length),
                          speed=args.speed, transient=args.transient,
                          settle_time=args.settle_time)
    k_s, b_s = (float(v) for v in q.stiffness_damping(args.sprung_mass, args.fn, args.xi))
    seeds = np.arange(args.seed, args.seed + args.roads)
    t0 = time.perf_counter()
    values = run_monte_carlo(scenario, k_s, b_s, seeds)
    seconds = time.perf_counter() - t0
    limits = {"acc_rms": criteria.COMFORT_LIMIT,
              "fdyn_rms": criteria.safety_limit(vehicle.static_load)}
    write_csv(out / "roads.csv", {"seed": seeds, **values})
    title = (f"f_ns = {args.fn:g} Hz, ξ_s = {args.xi:g} (k_s = {k_s:.0f} N/m, b_s = "
             f"{b_s:.0f} N·s/m); K = {args.road_k:g}, v = {args.speed:g} m/s, "
             f"L = {args.length:g} m, m_s = {args.sprung_mass:g} kg, transient {args.transient}")
    files.save_figure(plot_histograms(values, limits, title), out / "histograms.png")
    stats = {name: statistics(values[name], limits.get(name)) for name in METRICS}
    failed = int((values["status"] != 0).sum())
    write_json(out / "summary.json", {
        "settings": vars(args), "seeds": [int(seeds[0]), int(seeds[-1])],
        "design": {"f_ns": args.fn, "xi": args.xi, "k_s": k_s, "b_s": b_s},
        "failed": failed, "seconds": seconds, "statistics": stats})
    print(f"# Monte Carlo: {args.roads:,} roads ({failed} failed) in {seconds:.1f} s; {title}")
    for name, unit in (("acc_rms", "m/s²"), ("fdyn_rms", "N"), ("travel_max", "m")):
        s = stats[name]
        line = (f"  {name:<10} mean {s['mean']:.4g} ± {s['sem']:.2g} {unit} (s.e.), "
                f"5/50/95 %: {s['p05']:.4g} / {s['p50']:.4g} / {s['p95']:.4g}")
        if "limit" in s:
            line += f"; {100 * s['fraction_above_limit']:.1f} % of roads above {s['limit']:g}"
        print(line)
    print(f"# wrote {out}/roads.csv, histograms.png, summary.json")
    return 0


if __name__ == "__main__":
    compilation_cache.enable()  # as the CLI: a second run loads its programs from disk
    sys.exit(main())
