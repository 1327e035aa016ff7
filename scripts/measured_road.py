"""A measured road file: describe it (IRI, ISO 8608 roughness, waviness and class) and drive a
few suspension designs over it at several speeds.

The study: measured profiles come as stations x (m) and heights h (m), any spacing. Without
``--road`` the script first makes such a file itself, a stand-in for a profilometer's: an
eq. 15 road (K = ``--road-k``, seed ``--seed``) read at irregular stations ~5 cm apart, with
0.3 mm of measurement noise, a 25 mm speed hump and a 30 mm pothole; it writes it as
``road.csv`` and then reads it back like any other file (:func:`qcm_jax.profiles.read_profile`).
With ``--road FILE`` it reads yours (CSV with columns x, h; or an OpenCRG ``.crg`` with
``pip install 'qcm-jax[crg]'``).

The road is described as a car at the first speed samples it (:func:`qcm_jax.descriptors.
road_sets`: the IRI of ASTM E1926 in m/km, the fitted G_d(n0) and waviness w of ISO 8608 and
the class letter; for the made-up file also the smooth eq. 15 road before the defects, to show
what the hump, the pothole and the noise do to each). Each design (``--fn`` × ``--xi``) is then
simulated over the road at each of ``--speeds`` (a measured road is one road: no seeds), and
judged for comfort (RMS z̈_s ≤ 0.315 m/s², ISO 2631) and safety (RMS F_dyn ≤ 25 % of F_stat,
625 N for the paper's car), with the peak tyre force and the time the wheel is off the ground.

Writes into ``--out`` (default ``out/measured_road``; files of the same name are replaced):

* ``road.csv``: the made-up road (columns x, h in m; not with ``--road``);
* ``road.png``, ``road_psd.png``: the profile as driven, and its PSD against the fitted ISO
  8608 line;
* ``results.csv``: one row per (speed, design): speed (m/s), f_ns (Hz), xi, k_s (N/m),
  b_s (N·s/m), acc_rms (m/s²), fdyn_rms (N), travel_rms (m), fdyn_max (N), travel_max (m),
  liftoff_fraction, comfort, safety_margin;
* ``results.png``: RMS z̈_s, RMS F_dyn and the peak travel against the speed, per design;
* ``summary.json``: the settings, the road's descriptors, every result.

Run::

    python scripts/measured_road.py                       # a 400 m road, 3 × 2 designs, 4 speeds
    python scripts/measured_road.py --quick               # a 60 m road, 2 designs, 2 speeds
    python scripts/measured_road.py --road my_profile.csv --speeds 10 20 --fn 1.2 --xi 0.3
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
from matplotlib.figure import Figure

import qcm_jax as q
from qcm_jax import compilation_cache, criteria, descriptors, files, plots, profiles
from qcm_jax.csv_writer import write_csv
from qcm_jax.serialize import write_json

METRICS = ("acc_rms", "fdyn_rms", "travel_rms", "fdyn_max", "travel_max", "liftoff_fraction")
STATION_STEP = 0.05  # m, the made-up profilometer's mean spacing
NOISE = 0.3e-3  # m, its measurement noise (RMS)


def smooth_road(length: float, k: float, seed: int, dx: float = 0.01):
    """An eq. 15 road of ``length`` m sampled every ``dx`` m: ``(x, h)`` (m), starting at
    h = 0 (a car at rest meets no step)."""
    spec = q.RoadSpec(k=k, length=length)
    h = np.asarray(q.road_samples(spec, [seed], speed=dx, dt=1.0), np.float64)[0]
    return np.arange(h.size) * dx, h - h[0]


def make_measured_road(length: float, k: float, seed: int):
    """A made-up measurement of the eq. 15 road: ``(x, h)`` (m) at irregular stations
    (``STATION_STEP`` ± 40 %), with noise, a speed hump at 40 % of the length and a pothole
    at 70 %. Reproducible: the noise and the stations come from ``seed`` too."""
    x_fine, h_fine = smooth_road(length, k, seed)
    rng = np.random.default_rng(seed)
    steps = STATION_STEP * rng.uniform(0.6, 1.4, int(length / STATION_STEP) + 2)
    x = np.concatenate([[0.0], np.cumsum(steps)])
    x = x[x <= x_fine[-1]]
    h = np.interp(x, x_fine, h_fine) + NOISE * rng.standard_normal(x.size)
    h[0] = 0.0
    h += _cosine_bump(x, 0.4 * length, 2.0, 0.025)  # speed hump: 25 mm over 2 m
    h -= _cosine_bump(x, 0.7 * length, 0.6, 0.030)  # pothole: 30 mm deep, 0.6 m long
    return x, h


def _cosine_bump(x: np.ndarray, centre: float, width: float, height: float) -> np.ndarray:
    """A raised-cosine bump of ``height`` m over ``width`` m centred at ``centre`` m."""
    u = (x - centre) / width
    return np.where(np.abs(u) < 0.5, 0.5 * height * (1 + np.cos(2 * np.pi * u)), 0.0)


def describe(scenario: q.Scenario, label: str | None = None):
    """The road sets (:func:`qcm_jax.descriptors.road_sets`) of the scenario's road at its
    speed, and the descriptors of the first as a dict (labelled ``label`` if given)."""
    sets = descriptors.road_sets(scenario, [0])
    if label is not None:
        sets = [s._replace(label=label) for s in sets]
    return sets, sets[0].descriptors[0].as_dict()


def run_designs(road: q.RoadSpec, speeds, fn, xi, sprung_mass: float) -> dict:
    """Every design of the grid ``fn × xi`` over the road at every speed: columns of one row
    per (speed, design), the speed varying slowest."""
    F, X = (a.ravel() for a in np.meshgrid(fn, xi, indexing="ij"))
    k_s, b_s = q.stiffness_damping(sprung_mass, F, X)
    vehicle = q.Vehicle(sprung_mass=sprung_mass)
    cols = {name: [] for name in ("speed", "f_ns", "xi", "k_s", "b_s", *METRICS)}
    for v in speeds:
        m = q.simulate(q.Scenario(vehicle=vehicle, road=road, speed=float(v)), k_s, b_s, [0])
        for name, values in (("speed", np.full(F.size, float(v))), ("f_ns", F), ("xi", X),
                             ("k_s", k_s), ("b_s", b_s)):
            cols[name].append(np.asarray(values, np.float64))
        for name in METRICS:
            cols[name].append(np.asarray(getattr(m, name), np.float64)[0])
    cols = {name: np.concatenate(parts) for name, parts in cols.items()}
    cols["comfort"] = criteria.comfort_label(cols["acc_rms"])
    cols["safety_margin"] = criteria.safety_margin(cols["fdyn_rms"], vehicle.static_load)
    return cols


def plot_results(cols: dict, fdyn_limit: float, title: str) -> Figure:
    """RMS z̈_s, RMS F_dyn (with the comfort and safety limits) and the peak travel against
    the speed, one line per design."""
    fig = Figure(figsize=(15.0, 4.8), layout="constrained")
    axes = fig.subplots(1, 3)
    designs = sorted({(f, x) for f, x in zip(cols["f_ns"], cols["xi"])})
    panels = (("acc_rms", "RMS sprung-mass acceleration z̈_s (m/s²)", criteria.COMFORT_LIMIT,
               "comfort limit 0.315 m/s²"),
              ("fdyn_rms", "RMS dynamic tyre force F_dyn (N)", fdyn_limit,
               f"safety limit {fdyn_limit:g} N"),
              ("travel_max", "peak suspension travel |z_s − z_p| (m)", None, None))
    for ax, (name, label, limit, limit_text) in zip(axes, panels):
        for i, (f, x) in enumerate(designs):
            rows = (cols["f_ns"] == f) & (cols["xi"] == x)
            ax.plot(cols["speed"][rows], cols[name][rows], "o-", color=f"C{i}",
                    label=f"f_ns = {f:g} Hz, ξ_s = {x:g}")
        if limit is not None:
            ax.axhline(limit, color="#D55E00", lw=2.0, ls="--", label=limit_text)
        ax.set_xlabel("speed v (m/s)")
        ax.set_ylabel(label)
        ax.set_ylim(bottom=0.0)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="best")
    axes[1].legend(handles=axes[1].get_lines()[-1:], fontsize=8, loc="best")
    fig.suptitle(f"Designs over a measured road\n{title}", fontsize=11)
    return fig


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true",
                   help="small sizes for a smoke run (flags given still win)")
    p.add_argument("--out", default="out/measured_road", help="output folder")
    p.add_argument("--road", default=None, help="a road file (CSV x,h in m, or .crg) instead "
                                                "of the made-up one")
    p.add_argument("--length", type=float, default=400.0, help="made-up road's length, m (400)")
    p.add_argument("--road-k", type=float, default=3.0, help="its eq. 15 constant K (3)")
    p.add_argument("--seed", type=int, default=0, help="its seed (phases, stations, noise)")
    p.add_argument("--speeds", type=float, nargs="+", default=[10.0, 15.0, 20.0, 30.0],
                   help="speeds, m/s (10 15 20 30)")
    p.add_argument("--fn", type=float, nargs="+", default=[1.0, 1.5, 2.0],
                   help="natural frequencies f_ns, Hz (1 1.5 2)")
    p.add_argument("--xi", type=float, nargs="+", default=[0.2, 0.4],
                   help="damping ratios ξ_s (0.2 0.4)")
    p.add_argument("--sprung-mass", type=float, default=250.0, help="m_s, kg (250)")
    if p.parse_args(argv).quick:  # smaller defaults; flags given still win
        p.set_defaults(length=60.0, speeds=[10.0, 20.0], fn=[1.0, 2.0], xi=[0.3])
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    out = files.prepare_out_dir(args.out, force=True)
    t0 = time.perf_counter()
    path = args.road
    if path is None:
        x, h = make_measured_road(args.length, args.road_k, args.seed)
        path = write_csv(out / "road.csv", {"x": x, "h": h}, float_format="%.9g")
    profile = profiles.read_profile(path)
    road = profiles.with_profile(q.RoadSpec(), profile)
    first = q.Scenario(road=road, speed=args.speeds[0])
    sets, described = describe(first)
    reference = None
    if args.road is None:  # the same road before the hump, the pothole and the noise
        xs, hs = smooth_road(args.length, args.road_k, args.seed)
        smooth = profiles.with_profile(q.RoadSpec(), profiles.RoadProfile(
            xs, hs, source=f"eq. 15, K = {args.road_k:g}, before the defects"))
        smooth_sets, reference = describe(q.Scenario(road=smooth, speed=args.speeds[0]))
        sets = sets + smooth_sets
    scene = f"{profile.source}: {profile.length:.1f} m, sampled at v = {args.speeds[0]:g} m/s"
    files.save_figure(plots.plot_road_sets(sets, title=scene), out / "road.png")
    files.save_figure(plots.plot_road_set_psds(sets, title=scene), out / "road_psd.png")
    cols = run_designs(road, args.speeds, np.asarray(args.fn), np.asarray(args.xi),
                       args.sprung_mass)
    seconds = time.perf_counter() - t0
    write_csv(out / "results.csv", cols)
    fdyn_limit = criteria.safety_limit(q.Vehicle(sprung_mass=args.sprung_mass).static_load)
    title = f"{profile.source} ({profile.length:.1f} m), m_s = {args.sprung_mass:g} kg"
    files.save_figure(plot_results(cols, fdyn_limit, title), out / "results.png")
    write_json(out / "summary.json", {
        "settings": vars(args), "road_file": str(path), "descriptors": described,
        "descriptors_before_defects": reference, "seconds": seconds,
        "results": [{k: v[i] for k, v in cols.items()} for i in range(len(cols["speed"]))]})

    def line(d):
        gd = "n/a" if d["gd_n0_m3"] is None else f"{d['gd_n0_m3'] * 1e6:.3g}e-6 m³"
        w = "n/a" if d["waviness"] is None else f"{d['waviness']:.2f}"
        iri = "n/a" if d["iri_m_per_km"] is None else f"{d['iri_m_per_km']:.2f} m/km"
        return f"IRI {iri}, G_d(n0) {gd}, w {w}, class {d['iso_class']}"

    print(f"# measured road {profile.source}: {profile.x.size:,} points over "
          f"{profile.length:.1f} m; {line(described)}")
    if reference is not None:
        print(f"  before the hump, pothole and noise: {line(reference)}")
    print(f"  {'v (m/s)':>7}  {'f_ns':>5}  {'xi':>4}  {'acc (m/s²)':>10}  {'F_dyn (N)':>9}  "
          f"{'peak F_dyn':>10}  {'travel (m)':>10}  {'off ground':>10}")
    for i in range(len(cols["speed"])):
        print(f"  {cols['speed'][i]:>7g}  {cols['f_ns'][i]:>5g}  {cols['xi'][i]:>4g}  "
              f"{cols['acc_rms'][i]:>10.3f}  {cols['fdyn_rms'][i]:>9.0f}  "
              f"{cols['fdyn_max'][i]:>10.0f}  {cols['travel_max'][i]:>10.4f}  "
              f"{100 * cols['liftoff_fraction'][i]:>9.2f}%")
    print(f"# wrote {out}: results.csv, results.png, road.png, road_psd.png, summary.json"
          + ("" if args.road else ", road.csv") + f" ({seconds:.1f} s)")
    return 0


if __name__ == "__main__":
    compilation_cache.enable()  # as the CLI: a second run loads its programs from disk
    sys.exit(main())
