"""Tune a suspension by gradient descent through the simulator, and ask which vehicle parameter
matters most: ``jax.grad`` and ``jax.jacfwd`` through :func:`qcm_jax.simulate`.

The study: for each sprung mass of ``--masses`` (an empty and a laden car), the natural
frequency f_ns and damping ratio ξ_s that minimize the mean RMS sprung-mass acceleration over
``--seeds`` roads while the mean RMS dynamic tyre force stays within the safety limit of eq. 3
(25 % of the static load m_s·g: 625 N for the paper's 250 kg), in the paper's box f_ns ∈ [1, 4]
Hz, ξ_s ∈ [0.1, 0.9], on the harsh condition of Table 5 by default (K = 3, v = 40 m/s). The
constraint enters as a log barrier (every design accepted is feasible; its weight lowered
stage by stage), and (f_ns, ξ_s) take projected steepest-descent steps, with backtracking,
on the exact gradient of the time-domain simulation (every step one call of one compiled
program: a new design compiles nothing). Each result is checked against a grid of ``--grid`` ×
``--grid`` designs simulated by ordinary ``simulate`` calls over the same roads (no derivative
involved): the descent's design should be as good as the grid's best feasible one, or better.

At each tuned design, ``jax.jacfwd`` gives the derivatives of both metrics with respect to the
vehicle's parameters (m_s, m_p, k_p, c_p) and the road's class constant K, as elasticities
(∂ln metric / ∂ln parameter; for K, per unit of K, which is ln 2 for every metric of this linear
model: raising K by 1 doubles the road): which parameter the design is most sensitive to.

Writes into ``--out`` (default ``out/gradient_tuning``; files of the same name are replaced):

* ``designs.csv``: one row per mass: sprung_mass (kg), f_ns (Hz), xi, k_s (N/m), b_s (N·s/m),
  acc_rms (m/s²), fdyn_rms (N), fdyn_limit (N), steps (accepted), and the grid's best
  feasible design (grid_f_ns, grid_xi, grid_acc_rms, grid_fdyn_rms);
* ``sensitivities.csv``: one row per (mass, parameter): value, d_acc_rms, d_fdyn_rms (per unit
  of the parameter), elasticity_acc_rms, elasticity_fdyn_rms;
* ``paths.png``: per mass, the descent's path over the grid's map of RMS z̈_s, with the
  F_dyn limit's contour;
* ``summary.json``: the settings and every number above.

Run::

    python scripts/gradient_tuning.py                     # 250 and 350 kg, 8 roads of 250 m
    python scripts/gradient_tuning.py --quick             # 30 m roads, 4 seeds, fewer steps
    python scripts/gradient_tuning.py --masses 250 --road-k 2 --speed 30 --steps 100
"""

from __future__ import annotations

import argparse
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
from matplotlib.figure import Figure

import qcm_jax as q
from qcm_jax import compilation_cache, files
from qcm_jax.csv_writer import write_csv
from qcm_jax.serialize import write_json

BOX = ((1.0, 4.0), (0.1, 0.9))  # f_ns (Hz), ξ_s: the paper's design space (eqs. 17-18)
VEHICLE_PARAMETERS = ("sprung_mass", "unsprung_mass", "tyre_stiffness", "tyre_damping")


def scenario(args, sprung_mass) -> q.Scenario:
    return q.Scenario(vehicle=q.Vehicle(sprung_mass=sprung_mass),
                      road=q.RoadSpec(k=args.road_k, length=args.length), speed=args.speed)


def metrics(sc: q.Scenario, f_ns, xi, seeds):
    """Mean RMS z̈_s (m/s²) and mean RMS F_dyn (N) of one design over ``seeds``; traceable."""
    k_s, b_s = q.stiffness_damping(sc.vehicle.sprung_mass, f_ns, xi)
    m = q.simulate(sc, jnp.reshape(k_s, (1,)), jnp.reshape(b_s, (1,)), seeds)
    return jnp.mean(m.acc_rms), jnp.mean(m.fdyn_rms)


def limit_of(sprung_mass: float, g: float = 10.0) -> float:
    return 0.25 * sprung_mass * g  # eq. 3: R ≥ 0.75


def tune(sc: q.Scenario, seeds, steps: int, barrier: float):
    """Projected steepest descent with backtracking on (f_ns, ξ_s) scaled to [0, 1]², the
    loss RMS z̈_s / its value at the start − μ · ln(1 − F_dyn / limit): a log barrier, so every
    accepted design is feasible. μ goes 10⁻², 10⁻³, … down to ``barrier`` (each stage from the
    last one's design, at most ``steps`` steps), so the design ends close to the limit when the
    limit is what stops it. Returns the accepted designs ``(k, 2)``, the start first.

    Each step is one ``jax.value_and_grad`` of the simulation; a trial point is an ordinary
    ``simulate`` call (the same numbers as the traced one, bit for bit)."""
    limit = limit_of(float(sc.vehicle.sprung_mass))
    lo, hi = np.array([b[0] for b in BOX]), np.array([b[1] for b in BOX])
    acc0 = float(metrics(sc, 2.5, 0.5, seeds)[0])  # the objective's scale, at the start

    def loss(u, mu):
        f_ns, xi = lo + u * (hi - lo)
        acc, fdyn = metrics(sc, f_ns, xi, seeds)
        slack = 1.0 - fdyn / limit
        return jnp.where(slack > 0, acc / acc0 - mu * jnp.log(slack), jnp.inf)

    value_and_grad = jax.value_and_grad(loss)
    u = np.array([0.5, 0.5])  # the box's centre: 2.5 Hz, ξ_s = 0.5
    path = [lo + u * (hi - lo)]
    mu = 1e-2
    while True:
        step = 0.2
        for _ in range(steps):
            value, g = value_and_grad(jnp.asarray(u), mu)
            g = np.asarray(g, dtype=np.float64)
            if not np.isfinite(g).all() or not np.any(g):
                break
            direction = g / np.linalg.norm(g)
            step = min(2 * step, 0.2)
            while step >= 1e-3:  # halve until the loss decreases
                trial = np.clip(u - step * direction, 0.0, 1.0)
                if np.any(trial != u) and float(loss(trial, mu)) < float(value):
                    break
                step /= 2
            else:
                break  # no decrease at 10⁻³ of the box: this stage has converged
            u = trial
            path.append(lo + u * (hi - lo))
        if mu <= barrier:
            return np.array(path)
        mu = max(mu / 10, barrier)


def grid(sc: q.Scenario, seeds, n: int):
    """Mean RMS z̈_s and F_dyn over an n × n grid of the box, by ordinary ``simulate`` calls:
    ``(f_ns (n,), xi (n,), acc (n, n), fdyn (n, n))``, indexed [xi, f_ns]."""
    f_ns, xi = np.linspace(*BOX[0], n), np.linspace(*BOX[1], n)
    F, X = np.meshgrid(f_ns, xi)
    k_s, b_s = q.stiffness_damping(float(sc.vehicle.sprung_mass), F.ravel(), X.ravel())
    m = q.simulate(sc, k_s, b_s, seeds)
    return f_ns, xi, m.acc_rms.mean(0).reshape(n, n), m.fdyn_rms.mean(0).reshape(n, n)


def sensitivities(sc: q.Scenario, f_ns: float, xi: float, seeds) -> list[dict]:
    """∂(acc, F_dyn)/∂θ at the design, θ the vehicle's parameters and the road's K
    (``jax.jacfwd``; k_s and b_s held fixed, so a heavier body is the same hardware)."""
    k_s, b_s = q.stiffness_damping(float(sc.vehicle.sprung_mass), f_ns, xi)
    theta = {name: float(getattr(sc.vehicle, name)) for name in VEHICLE_PARAMETERS}
    theta["road_k"] = float(sc.road.k)

    def of(p):
        s = sc._replace(vehicle=sc.vehicle._replace(**{k: p[k] for k in VEHICLE_PARAMETERS}),
                        road=sc.road._replace(k=p["road_k"]))
        m = q.simulate(s, jnp.array([k_s]), jnp.array([b_s]), seeds)
        return jnp.stack([jnp.mean(m.acc_rms), jnp.mean(m.fdyn_rms)])

    values = np.asarray(of(theta))
    jac = jax.jacfwd(of)(theta)
    rows = []
    for name, value in theta.items():
        d = np.asarray(jac[name], dtype=np.float64)
        scale = value if name != "road_k" else 1.0  # K: per unit of K (it is a log₂ already)
        rows.append({"parameter": name, "value": value, "d_acc_rms": d[0], "d_fdyn_rms": d[1],
                     "elasticity_acc_rms": d[0] * scale / values[0],
                     "elasticity_fdyn_rms": d[1] * scale / values[1]})
    return rows


def plot_paths(maps: list[dict], title: str) -> Figure:
    fig = Figure(figsize=(6.0 * len(maps), 4.8), layout="constrained")
    for i, r in enumerate(maps):
        ax = fig.add_subplot(1, len(maps), i + 1)
        image = ax.contourf(r["grid_f_ns"], r["grid_xi"], r["grid_acc"], levels=20,
                            cmap="viridis")
        fig.colorbar(image, ax=ax, label="mean RMS z̈_s (m/s²)")
        ax.contour(r["grid_f_ns"], r["grid_xi"], r["grid_fdyn"], levels=[r["limit"]],
                   colors="tab:red", linewidths=1.5)
        path = r["path"]
        ax.plot(path[:, 0], path[:, 1], "w.-", ms=3, lw=1, label="gradient descent")
        ax.plot(*path[-1], "w*", ms=14, mec="k", label="tuned")
        ax.plot(r["grid_best"][0], r["grid_best"][1], "s", mfc="none", mec="tab:orange",
                ms=10, mew=2, label="grid's best feasible")
        ax.set_xlim(BOX[0][0] - 0.05, BOX[0][1] + 0.05)  # a design on the box's edge shows
        ax.set_ylim(BOX[1][0] - 0.02, BOX[1][1] + 0.02)
        ax.set_xlabel("f_ns (Hz)")
        ax.set_ylabel("ξ_s")
        ax.set_title(f"m_s = {r['mass']:g} kg; red: RMS F_dyn = {r['limit']:.0f} N")
        ax.legend(loc="upper right", fontsize=8)
    fig.suptitle(f"Gradient tuning over the simulator\n{title}", fontsize=11)
    return fig


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true",
                   help="small sizes for a smoke run (flags given still win)")
    p.add_argument("--out", default="out/gradient_tuning", help="output folder")
    p.add_argument("--masses", type=float, nargs="+", default=[250.0, 350.0],
                   help="sprung masses m_s, kg (250 350)")
    p.add_argument("--road-k", type=float, default=3.0, help="eq. 15 constant K (3)")
    p.add_argument("--speed", type=float, default=40.0, help="speed, m/s (40)")
    p.add_argument("--length", type=float, default=250.0, help="road length, m (250)")
    p.add_argument("--seeds", type=int, default=8, help="roads 0 … N−1 (8)")
    p.add_argument("--steps", type=int, default=40,
                   help="most gradient steps per barrier stage (40)")
    p.add_argument("--barrier", type=float, default=1e-5,
                   help="the F_dyn limit's log-barrier weight at the end (1e-5)")
    p.add_argument("--grid", type=int, default=25, help="the check grid's points per axis (25)")
    args = p.parse_args(argv)
    if args.quick:  # smaller defaults; flags given still win
        p.set_defaults(length=30.0, seeds=4, steps=15, grid=8)
        args = p.parse_args(argv)
    for name in ("seeds", "steps", "grid"):
        if getattr(args, name) < (2 if name == "grid" else 1):
            p.error(f"--{name} = {getattr(args, name)}: too small")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    out = files.prepare_out_dir(args.out, force=True)
    t0 = time.perf_counter()
    seeds = np.arange(args.seeds)
    designs, sens, maps = [], [], []
    for mass in args.masses:
        sc = scenario(args, mass)
        limit = limit_of(mass)
        path = tune(sc, seeds, args.steps, args.barrier)
        f_ns, xi = path[-1]
        acc, fdyn = (float(x) for x in metrics(sc, float(f_ns), float(xi), seeds))
        gf, gx, gacc, gfdyn = grid(sc, seeds, args.grid)
        feasible = np.where(gfdyn <= limit, gacc, np.inf)
        j, i = np.unravel_index(np.argmin(feasible), feasible.shape)
        k_s, b_s = q.stiffness_damping(mass, f_ns, xi)
        designs.append({"sprung_mass": mass, "f_ns": float(f_ns), "xi": float(xi),
                        "k_s": float(k_s), "b_s": float(b_s), "acc_rms": acc,
                        "fdyn_rms": fdyn, "fdyn_limit": limit, "steps": len(path) - 1,
                        "grid_f_ns": float(gf[i]), "grid_xi": float(gx[j]),
                        "grid_acc_rms": float(gacc[j, i]), "grid_fdyn_rms": float(gfdyn[j, i])})
        sens += [{"sprung_mass": mass, **row}
                 for row in sensitivities(sc, float(f_ns), float(xi), seeds)]
        maps.append({"mass": mass, "limit": limit, "path": path, "grid_f_ns": gf,
                     "grid_xi": gx, "grid_acc": gacc, "grid_fdyn": gfdyn,
                     "grid_best": (gf[i], gx[j])})
    columns = {k: np.array([d[k] for d in designs]) for k in designs[0]}
    write_csv(out / "designs.csv", columns)
    write_csv(out / "sensitivities.csv",
              {k: np.array([r[k] for r in sens]) for k in sens[0]})
    title = (f"K = {args.road_k:g}, v = {args.speed:g} m/s, {args.seeds} roads of "
             f"{args.length:g} m")
    files.save_figure(plot_paths(maps, title), out / "paths.png")
    seconds = time.perf_counter() - t0
    write_json(out / "summary.json", {
        "settings": {**vars(args), "box": BOX},
        "designs": designs, "sensitivities": sens,
        "paths": {str(m["mass"]): m["path"].tolist() for m in maps}, "seconds": seconds})
    print(f"# gradient tuning: {title}")
    for d in designs:
        print(f"  m_s = {d['sprung_mass']:g} kg: f_ns = {d['f_ns']:.3f} Hz, ξ_s = {d['xi']:.3f}, "
              f"RMS z̈_s = {d['acc_rms']:.3f} m/s², RMS F_dyn = {d['fdyn_rms']:.0f} N "
              f"(limit {d['fdyn_limit']:.0f}); the grid's best feasible: f_ns = "
              f"{d['grid_f_ns']:.3f} Hz, ξ_s = {d['grid_xi']:.3f}, {d['grid_acc_rms']:.3f} m/s²")
    for mass in args.masses:
        top = max((r for r in sens if r["sprung_mass"] == mass),
                  key=lambda r: abs(r["elasticity_acc_rms"]))
        print(f"  m_s = {mass:g} kg: RMS z̈_s is most sensitive to {top['parameter']} "
              f"(elasticity {top['elasticity_acc_rms']:+.2f})")
    print(f"# wrote {out}: designs.csv, sensitivities.csv, paths.png, summary.json "
          f"({seconds:.1f} s)")
    return 0


if __name__ == "__main__":
    compilation_cache.enable()  # as the CLI: a second run loads its programs from disk
    sys.exit(main())
