"""The ``qcm-jax`` command line: parse, validate, delegate, write.

Every command follows the same path: flags (and an optional ``--config`` TOML file) become one
settings dict (:mod:`qcm_jax.scenario`), everything is validated before any computation or
file, the work is delegated to the library, and outputs are written atomically. A mistake gives
one line on stderr and exit status 2; nothing is written.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

__all__ = ["main"]

PROG = "qcm-jax"


class UsageError(ValueError):
    """A malformed command line."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, no usage block
        words = self.prog.split()
        raise UsageError(f"{words[-1]}: {message}" if len(words) > 1 else message)


# ---------------------------------------------------------------------------------------------
# Flags: each scenario flag names its (section, key) in the settings.
# ---------------------------------------------------------------------------------------------

# flag, section, key, kind ("scalar" or "list"), help
_SCENARIO_FLAGS = [
    ("--sprung-mass", "vehicle", "sprung_mass", "scalar", "m_s, kg (250)"),
    ("--unsprung-mass", "vehicle", "unsprung_mass", "scalar", "m_p, kg (40)"),
    ("--tyre-stiffness", "vehicle", "tyre_stiffness", "scalar", "k_p, N/m (200000)"),
    ("--g", "vehicle", "g", "scalar", "gravity for the static load, m/s² (10)"),
    ("--static-force", "vehicle", "static_force", "scalar", "F_stat, N (0 = m_s·g)"),
    ("--length", "road", "length", "scalar", "road length L, m (250)"),
    ("--n-max", "road", "n_max", "scalar", "highest spatial frequency, cycles/m (4)"),
    ("--n0", "road", "n0", "scalar", "reference spatial frequency, cycles/m (0.1)"),
    ("--dt", "simulation", "dt", "scalar", "time step, s (0.001)"),
    ("--method", "simulation", "method", "scalar", "time | spectral"),
    ("--hold", "simulation", "hold", "scalar", "foh (as lsim) | zoh"),
    ("--transient", "simulation", "transient", "scalar", "include | discard"),
    ("--settle-time", "simulation", "settle_time", "scalar", "lead-in discarded, s (2)"),
    ("--seed", "simulation", "seed", "scalar", "first road seed S (0)"),
    ("--seeds", "simulation", "seeds", "scalar", "number of roads N: seeds S … S+N−1 (1)"),
    ("--comfort", "simulation", "comfort", "scalar", "unweighted (paper) | weighted (ISO 2631)"),
]
_SINGLE_ROAD = [
    ("--road-k", "road", "k", "scalar", "eq. 15 class constant K (2)"),
    ("--iso-class", "road", "iso_class", "scalar", "ISO 8608 class A–H instead of K"),
    ("--speed", "simulation", "speed", "scalar", "speed, m/s (30)"),
]
_DESIGN = [
    ("--fn", "design", "fn", "list", "natural frequencies f_ns, Hz: 1 1.5 | 1,1.5 | 1:4:7"),
    ("--xi", "design", "xi", "list", "damping ratios ξ_s (a grid with --fn)"),
    ("--ks", "design", "ks", "list", "stiffness k_s, N/m (with --bs, replaces --fn/--xi)"),
    ("--bs", "design", "bs", "list", "damping b_s, N·s/m"),
]
_SWEEP_AXES = [
    ("--fn", "sweep", "fn", "list", "f_ns grid, Hz (0:10:201)"),
    ("--xi", "sweep", "xi", "list", "ξ_s grid (0.1,0.3,0.5,0.7,0.9)"),
    ("--speed", "sweep", "speed", "list", "speeds, m/s (30)"),
    ("--road-k", "sweep", "road_k", "list", "road K values (2)"),
]
_OPTIMIZE = [
    ("--pop", "optimize", "pop", "scalar", "population size (100)"),
    ("--generations", "optimize", "generations", "scalar", "generations (100)"),
    ("--ga-seed", "optimize", "ga_seed", "scalar", "seed of the algorithm (0)"),
    ("--fn-min", "optimize", "fn_min", "scalar", "lower f_ns bound, Hz (1)"),
    ("--fn-max", "optimize", "fn_max", "scalar", "upper f_ns bound, Hz (4)"),
    ("--xi-min", "optimize", "xi_min", "scalar", "lower ξ_s bound (0.1)"),
    ("--xi-max", "optimize", "xi_max", "scalar", "upper ξ_s bound (0.9)"),
    ("--statistic", "optimize", "statistic", "scalar", "mean | quantile over the road seeds"),
    ("--quantile", "optimize", "quantile", "scalar", "quantile for --statistic quantile (0.9)"),
    ("--checkpoint-every", "optimize", "checkpoint_every", "scalar", "generations (10)"),
    ("--grid-fn", "optimize", "grid_fn", "scalar", "reference grid: f_ns points (300; 0 = none)"),
    ("--grid-xi", "optimize", "grid_xi", "scalar", "reference grid: ξ_s points (160)"),
]


def _dest(flag: str) -> str:
    return "opt_" + flag.lstrip("-").replace("-", "_")


def _add_flags(parser, table) -> None:
    for flag, _section, _key, kind, help_ in table:
        if kind == "list":
            parser.add_argument(flag, dest=_dest(flag), nargs="+", metavar="V", help=help_)
        else:
            parser.add_argument(flag, dest=_dest(flag), metavar="V", help=help_)


def _parse_number(flag: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise UsageError(f"{flag} = {text!r}: expected a number") from None
    if not math.isfinite(value):
        raise UsageError(f"{flag} = {text!r}: expected a finite number")
    return value


def parse_values(flag: str, tokens) -> list[float]:
    """``["1", "2,3", "0:10:5"]`` → floats. ``a:b:n`` is n points from a to b inclusive."""
    out: list[float] = []
    for token in tokens:
        for part in str(token).split(","):
            part = part.strip()
            if not part:
                raise UsageError(f"{flag} = {token!r}: empty value in list")
            if ":" in part:
                pieces = part.split(":")
                if len(pieces) != 3:
                    raise UsageError(f"{flag} = {part!r}: a range is start:stop:count")
                start, stop = (_parse_number(flag, p) for p in pieces[:2])
                count_f = _parse_number(flag, pieces[2])
                if count_f != int(count_f) or count_f < 1:
                    raise UsageError(f"{flag} = {part!r}: the count must be an integer ≥ 1")
                count = int(count_f)
                if count > 1 and not stop > start:
                    raise UsageError(
                        f"{flag} = {part!r}: empty or reversed range (need start < stop)"
                    )
                if count > 10_000_000:
                    raise UsageError(f"{flag} = {part!r}: at most 10,000,000 points")
                out.extend(np.linspace(start, stop, count).round(12).tolist())
            else:
                out.append(_parse_number(flag, part))
    return out


def _convert(flag: str, text: str, field):
    if field.kind == "bool":
        return bool(text)
    if field.kind == "str":
        return str(text).upper() if field.choices and all(
            len(c) <= 1 for c in field.choices) else str(text)
    value = _parse_number(flag, text)
    if field.kind == "int":
        if value != int(value):
            raise UsageError(f"{flag} = {text!r}: expected an integer")
        return int(value)
    return value


def _settings(args, tables, base: dict | None = None) -> dict:
    """Settings from ``--config`` (or ``base``, or the paper's defaults) with the flags on top."""
    from qcm_jax import config, scenario

    preset = getattr(args, "preset_settings", None)
    if preset is not None:  # qcm-jax rerun: the settings recorded in meta.json, as they were
        return scenario.check(preset)
    if getattr(args, "config", None):
        settings = config.load_scenario(args.config, scenario.SCHEMA)
    elif base is not None:
        settings = base
    else:
        settings = scenario.defaults()
    overrides: dict = {}
    for table in tables:
        for flag, section, key, kind, _ in table:
            raw = getattr(args, _dest(flag), None)
            if raw is None:
                continue
            field = scenario.SCHEMA[section][key]
            if kind == "list":
                value = parse_values(flag, raw)
                if not value:
                    raise UsageError(f"{flag}: no values given")
            else:
                value = _convert(flag, raw, field)
            overrides.setdefault(section, {})[key] = config.check_value(field, value, flag)
    if getattr(args, "x64", False):
        overrides.setdefault("simulation", {})["x64"] = True
    settings = config.merge(settings, overrides, schema=scenario.SCHEMA)
    # One road description at a time: --road-k given on the command line beats a file's class.
    if "k" in overrides.get("road", {}) and "iso_class" not in overrides.get("road", {}):
        settings["road"]["iso_class"] = ""
    return settings


def _enable_x64(settings) -> np.dtype:
    import jax

    if settings["simulation"]["x64"]:
        jax.config.update("jax_enable_x64", True)
        return np.dtype(np.float64)
    return np.dtype(np.float32)


def _common(parser, *, out: str | None = "DIR") -> None:
    parser.add_argument("--config", metavar="FILE.toml", help="scenario file; flags override it")
    parser.add_argument("--x64", action="store_true", help="compute in float64")
    if out:
        parser.add_argument("--out", metavar=out, help="write the outputs here")
        parser.add_argument("--force", action="store_true",
                            help="allow writing into an existing non-empty --out")
    group = parser.add_argument_group("devices and processes (JAX's distributed runtime)")
    group.add_argument("--devices", metavar="N",
                       help="split the CPU into N XLA devices (default 1; env QCM_JAX_DEVICES);"
                            " results do not depend on it. See README: on CPU prefer processes")
    group.add_argument("--coordinator", metavar="HOST:PORT",
                       help="start jax.distributed with this coordinator (process 0's address)")
    group.add_argument("--num-processes", metavar="P", help="number of processes")
    group.add_argument("--process-id", metavar="I", help="this process's id in [0, P)")
    parser.add_argument("--progress", action="store_true", default=None,
                        help="always show the progress bar (default: on a terminal)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar, no table")


def _whole(flag: str, text, minimum: int) -> int | None:
    if text is None:
        return None
    value = _parse_number(flag, text)
    if value != int(value) or value < minimum:
        raise UsageError(f"{flag} = {text!r}: expected a whole number ≥ {minimum}")
    return int(value)


def _runtime_flags(args) -> tuple:
    """(processes, process id, coordinator, devices) from the flags, checked; starts nothing."""
    n_proc = _whole("--num-processes", getattr(args, "num_processes", None), 1)
    pid = _whole("--process-id", getattr(args, "process_id", None), 0)
    coordinator = getattr(args, "coordinator", None)
    if n_proc is not None and pid is not None and pid >= n_proc:
        raise UsageError(f"--process-id = {pid}: must be in [0, {n_proc}) for {n_proc} processes")
    if (n_proc is not None or pid is not None) and coordinator is None:
        raise UsageError("--num-processes/--process-id: need --coordinator HOST:PORT too")
    if coordinator is not None and (n_proc is None or pid is None):
        raise UsageError("--coordinator: needs --num-processes and --process-id")
    devices = _whole("--devices", getattr(args, "devices", None), 1)
    return n_proc, pid, coordinator, devices


def _setup_runtime(args) -> None:
    """Devices and processes, before JAX computes anything (see :mod:`qcm_jax.distributed`)."""
    from qcm_jax import distributed

    n_proc, pid, coordinator, devices = _runtime_flags(args)
    if devices is None:
        devices = distributed.devices_from_env()
    if devices is not None:
        distributed.use_cpu_devices(devices)
    if coordinator is not None:
        distributed.initialize(coordinator, n_proc, pid)


def _compilation_cache() -> None:
    """Persistent XLA compilation cache, so a second cold start skips compiling.

    ``QCM_JAX_CACHE_DIR`` (default ``~/.cache/qcm_jax/xla``; ``off`` disables it); JAX's own
    ``JAX_COMPILATION_CACHE_DIR`` wins when set.
    """
    import os

    import jax

    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return
    where = os.environ.get("QCM_JAX_CACHE_DIR", str(Path.home() / ".cache" / "qcm_jax" / "xla"))
    if where.lower() in ("", "off", "0", "none"):
        return
    try:
        Path(where).mkdir(parents=True, exist_ok=True)
    except OSError:
        return  # an unwritable home is no reason to fail; run without the cache
    jax.config.update("jax_compilation_cache_dir", where)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


def _writer() -> bool:
    from qcm_jax import distributed

    return distributed.is_writer()


def _progress_enabled(args):
    if getattr(args, "quiet", False):
        return False
    return True if getattr(args, "progress", None) else None


def _scenario_text(settings, scenario) -> str:
    from qcm_jax.road import road_k

    r = settings["road"]
    road = f"ISO class {r['iso_class']}" if r["iso_class"] else f"K = {road_k(scenario.road):g}"
    return (f"{road}, v = {scenario.speed:g} m/s, L = {r['length']:g} m, dt = {scenario.dt:g} s"
            f", {settings['simulation']['seeds']} road seed(s)")


# ---------------------------------------------------------------------------------------------
# Commands
# ---------------------------------------------------------------------------------------------


def _cmd_simulate(args) -> int:
    from qcm_jax import io, scenario as sc, tables
    from qcm_jax.progress import Progress
    from qcm_jax.road import road_k
    from qcm_jax.simulate import simulate, validate_scenario
    from qcm_jax.vehicle import validate_design

    settings = _settings(args, [_SCENARIO_FLAGS, _SINGLE_ROAD, _DESIGN])
    dtype = _enable_x64(settings)
    scenario = sc.build_scenario(settings)
    fn, xi, k_s, b_s = sc.design_grid(settings)
    seeds = sc.road_seeds(settings)
    validate_design(k_s, b_s)
    validate_scenario(scenario, k_s)
    if args.out and _writer():
        io.check_out_dir(args.out, force=args.force)
    method = settings["simulation"]["method"]
    total = len(k_s) * len(seeds)
    with Progress(total, "simulate", enabled=_progress_enabled(args)) as bar:
        metrics = simulate(scenario, k_s, b_s, seeds, method=method, dtype=dtype,
                           on_chunk=bar.update)
    columns = tables.simulation_columns(
        metrics, fn, xi, k_s, b_s, seeds, speed=scenario.speed, road_k=road_k(scenario.road),
        static_force=scenario.vehicle.static_load,
    )
    meta = io.run_meta(settings, seeds=seeds.tolist(), command=[PROG, *sys.argv[1:]])
    meta["command_name"] = "simulate"
    if args.out and _writer():
        out = io.prepare_out_dir(args.out, force=args.force)
        io.write_csv(out / "results.csv", columns)
        io.write_json(out / "results.json", {"results": tables.rows(columns), "meta": meta})
        io.write_json(out / "meta.json", meta)
    if not _writer():
        return 0
    if args.json:
        print(json.dumps({"results": tables.rows(columns), "meta": io.to_jsonable(meta)},
                         allow_nan=False))
    elif not args.quiet:
        print(f"# {_scenario_text(settings, scenario)}, method = {method}")
        print(tables.format_table(columns, ["f_ns", "xi", "k_s", "b_s", "seed", "acc_rms",
                                            "fdyn_rms", "travel_rms", "safety_margin",
                                            "comfort", "safe", "status"]))
        bad = int((columns["status"] != "ok").sum())
        if bad:
            print(f"# {bad} of {total} simulations failed (non-finite values)")
    return 0


def _road_ks(settings) -> list[tuple[str, float, str | None]]:
    """(label, K, class letter) of each road the road command draws."""
    from qcm_jax.road import k_from_psd, iso_class_psd

    ks = settings["sweep"]["road_k"]
    letters = settings["road"]["iso_class"]
    if letters:
        return [(f"ISO 8608 class {c}", float(k_from_psd(iso_class_psd(c)[1])), c)
                for c in letters.split(",")]
    if ks:
        return [(f"K = {k:g}", float(k), None) for k in ks]
    return [(f"K = {settings['road']['k']:g}", float(settings["road"]["k"]), None)]


def _cmd_road(args) -> int:
    from qcm_jax import io, scenario as sc
    from qcm_jax.road import periodogram, psd_at_n0, road_grid, road_samples, validate_road

    road_flags = [f for f in _SCENARIO_FLAGS if f[1] in ("road", "simulation")]
    road_flags += [("--speed", "simulation", "speed", "scalar", "")]
    road_flags += [("--road-k", "sweep", "road_k", "list", "")]
    if args.opt_iso_class:
        classes = [c.strip().upper() for t in args.opt_iso_class for c in t.split(",")]
        bad = [c for c in classes if len(c) != 1 or c not in "ABCDEFGH"]
        if bad:
            raise UsageError(f"--iso-class = {bad[0]!r}: expected letters of A–H")
        args.opt_iso_class = None
    else:
        classes = []
    settings = _settings(args, [road_flags])
    if classes:
        settings["road"]["iso_class"] = ",".join(classes)
    dtype = _enable_x64(settings)
    roads = _road_ks(settings)
    seeds = sc.road_seeds(settings)
    base = sc.build_scenario({**settings, "road": {**settings["road"], "iso_class": ""}})
    validate_road(base.road, base.speed, base.dt)
    outputs = [p for p in (args.out, args.plot, args.psd) if p]
    for path in outputs:
        _check_out_file(path, args.force)
    n_samples, length = road_grid(base.road, base.speed, base.dt)
    t = np.arange(n_samples + 1) * base.dt
    x = t * base.speed
    columns = {"t": t, "x": x}
    profiles, psds = [], []
    for label, k, _letter in roads:
        spec = base.road._replace(k=k, iso_class=None)
        h = np.asarray(road_samples(spec, seeds, base.speed, base.dt, dtype=dtype))
        for j, seed in enumerate(seeds):
            name = "h" if len(roads) == 1 and len(seeds) == 1 else f"h_k{k:g}_seed{seed}"
            columns[name] = h[j]
        profiles.append((label if len(seeds) == 1 else f"{label}, seed {seeds[0]}", x, h[0]))
        n, psd = periodogram(h, length)
        keep = n <= spec.n_max * (1 + 1e-9)
        psds.append((label, n[keep], psd[keep], float(psd_at_n0(k))))
    title = (f"eq. 15 roads, L = {length:.6g} m, n = 1/L … {base.road.n_max:g} cycles/m, "
             f"seed{'s' if len(seeds) > 1 else ''} {seeds[0]}"
             + (f"…{seeds[-1]}" if len(seeds) > 1 else ""))
    if args.out:
        io.write_csv(args.out, columns)
    if args.plot or args.psd:
        from qcm_jax import plots

        if args.plot:
            io.save_figure(plots.plot_roads(profiles, title=title), args.plot)
        if args.psd:
            io.save_figure(plots.plot_road_psd(psds, title=title), args.psd)
    if not args.quiet and not outputs:
        for label, _n, _p, gd in psds:
            h = columns[[c for c in columns if c.startswith("h")][0]]
            print(f"{label}: G_d(n0) = {gd:.3g} m³, RMS height {np.sqrt(np.mean(h**2)) * 1e3:.3g}"
                  f" mm over {length:.6g} m")
    return 0


def _check_out_file(path: str, force: bool) -> Path:
    """An output file may be written: its folder is writable, and it is new or --force."""
    from qcm_jax import io

    p = Path(path)
    if p.is_dir():
        raise UsageError(f"{path}: is a folder; expected a file name")
    if p.exists() and not force:
        raise UsageError(f"{path}: file exists (use --force to overwrite)")
    try:
        io.check_out_dir(p.parent if str(p.parent) else ".", force=True)
    except io.OutputError:
        raise UsageError(f"{path}: cannot write it, {p.parent} is not a writable folder"
                         ) from None
    return p


def _class_ks(args) -> list[float] | None:
    """``--iso-class`` letters (a list) as K values (the classes' geometric means)."""
    from qcm_jax.road import iso_class_psd, k_from_psd

    if not getattr(args, "opt_iso_class", None):
        return None
    letters = [c.strip().upper() for t in args.opt_iso_class for c in t.split(",")]
    bad = [c for c in letters if len(c) != 1 or c not in "ABCDEFGH"]
    if bad:
        raise UsageError(f"--iso-class = {bad[0]!r}: expected letters of A–H")
    args.opt_iso_class = None
    return [float(k_from_psd(iso_class_psd(c)[1])) for c in letters]


def _cmd_sweep(args) -> int:
    from qcm_jax import io, scenario as sc
    from qcm_jax.progress import Progress
    from qcm_jax.sweep import check_grid_size, run_sweep, summary_columns, to_npz_arrays
    from qcm_jax.tables import format_table

    class_ks = _class_ks(args)
    settings = _settings(args, [_SCENARIO_FLAGS, _SWEEP_AXES])
    if class_ks:
        settings["sweep"]["road_k"] = class_ks
    dtype = _enable_x64(settings)
    scenario = sc.build_scenario(settings)
    sw = settings["sweep"]
    seeds = sc.road_seeds(settings)
    n_total = (len(sw["speed"]) or 1) * (len(sw["road_k"]) or 1) * len(seeds) * len(sw["fn"]) \
        * len(sw["xi"])
    check_grid_size(n_total, len(seeds))
    if args.out and _writer():
        io.check_out_dir(args.out, force=args.force)
    with Progress(n_total, "sweep", enabled=_progress_enabled(args)) as bar:
        result = run_sweep(scenario, sw["fn"], sw["xi"], seeds, speeds=sw["speed"] or None,
                           road_ks=sw["road_k"] or None,
                           method=settings["simulation"]["method"], dtype=dtype,
                           on_chunk=bar.update)
    columns = summary_columns(result)
    failed = int((result.status != 0).sum())
    if args.out and _writer():
        out = io.prepare_out_dir(args.out, force=args.force)
        io.write_csv(out / "sweep.csv", columns)
        io.write_npz(out / "sweep.npz", **to_npz_arrays(result))
        meta = io.run_meta(settings, seeds=seeds.tolist(), command=[PROG, *sys.argv[1:]])
        meta["command_name"] = "sweep"
        meta["failed_simulations"] = failed
        if not args.no_figures:
            _sweep_figures(out, result, settings)
        io.write_json(out / "meta.json", meta)
    if not args.quiet and _writer():
        print(f"# sweep: {n_total:,} simulations, {failed} failed; "
              f"{_scenario_text(settings, scenario)}")
        print(format_table(columns, ["f_ns", "xi", "speed", "road_k", "acc_rms_mean",
                                     "acc_rms_std", "fdyn_rms_mean", "fdyn_rms_std"],
                           max_rows=20, more="all in sweep.csv" if args.out else "use --out DIR"))
    return 0


def _sweep_figures(out, result, settings) -> None:
    """fig6/fig7 curves (≤ 8 ξ values) and design-space maps (≥ 5 × 5 grids) per cell."""
    from qcm_jax import io, plots
    from qcm_jax.sweep import summarize

    speeds, ks = result.coords["speed"], result.coords["road_k"]
    fn, xi = result.coords["f_ns"], result.coords["xi"]
    n_seed = len(result.coords["seed"])
    for i, v in enumerate(speeds):
        for j, k in enumerate(ks):
            suffix = "" if len(speeds) * len(ks) == 1 else f"_v{v:g}_k{k:g}"
            title = (f"K = {k:g}, v = {v:g} m/s, L = {settings['road']['length']:g} m, "
                     f"{n_seed} road seed{'s' if n_seed > 1 else ''}")
            stats = {m: summarize(result.values[m][i, j], axis=0)
                     for m in ("acc_rms", "fdyn_rms")}
            if len(xi) <= 8 and len(fn) >= 2:
                for metric, name, fig_no in (("acc", "acc_rms", 6), ("fdyn", "fdyn_rms", 7)):
                    band = n_seed > 1
                    fig = plots.plot_metric_vs_fn(
                        fn, xi, stats[name]["mean"].T,
                        lo=stats[name]["p05"].T if band else None,
                        hi=stats[name]["p95"].T if band else None,
                        metric=metric, title=title,
                    )
                    label = "acc" if metric == "acc" else "fdyn"
                    io.save_figure(fig, out / f"fig{fig_no}_{label}_vs_fn{suffix}.png")
            if len(fn) >= 5 and len(xi) >= 5:
                fig = plots.plot_design_maps(fn, xi, stats["acc_rms"]["mean"],
                                             stats["fdyn_rms"]["mean"],
                                             title=f"design space (seed mean): {title}")
                io.save_figure(fig, out / f"design_maps{suffix}.png")


def _one_design(settings):
    from qcm_jax import scenario as sc

    fn, xi, k_s, b_s = sc.design_grid(settings)
    return fn, xi, k_s, b_s


def _cmd_wheel_load(args) -> int:
    from qcm_jax import io, plots, scenario as sc
    from qcm_jax.simulate import trajectories, validate_scenario
    from qcm_jax.vehicle import validate_design

    settings = _settings(args, [_SCENARIO_FLAGS, _SINGLE_ROAD, _DESIGN])
    dtype = _enable_x64(settings)
    scenario = sc.build_scenario(settings)
    fn, xi, k_s, b_s = _one_design(settings)
    if len(k_s) != 1:
        raise UsageError(f"wheel-load: draws one design, got {len(k_s)} (give one --fn/--xi)")
    validate_design(k_s, b_s)
    validate_scenario(scenario, k_s)
    p = _check_out_file(args.plot, args.force)
    seed = int(sc.road_seeds(settings)[0])
    t, _h, y = trajectories(scenario, k_s, b_s, [seed], dtype=dtype)
    title = (f"f_ns = {fn[0]:.3g} Hz, ξ_s = {xi[0]:.3g} (k_s = {k_s[0]:.0f} N/m, "
             f"b_s = {b_s[0]:.0f} N·s/m); {_scenario_text(settings, scenario)}, seed {seed}")
    io.save_figure(plots.plot_wheel_load(t, y[0, 0, :, 1], scenario.vehicle.static_load,
                                         title=title), p)
    return 0


def _cmd_response(args) -> int:
    from qcm_jax import io, plots, scenario as sc
    from qcm_jax.vehicle import mode_frequencies_hz, transfer_functions, validate_design
    from qcm_jax.weighting import wk_response

    settings = _settings(args, [_SCENARIO_FLAGS, _SINGLE_ROAD, _DESIGN])
    scenario = sc.build_scenario(settings)
    fn, xi, k_s, b_s = _one_design(settings)
    validate_design(k_s, b_s)
    p = _check_out_file(args.plot, args.force)
    f = np.logspace(-1, 2, 1200)
    responses, modes = [], []
    weighted = settings["simulation"]["comfort"] == "weighted"
    for i in range(len(k_s)):
        h_acc, h_fdyn, _ = transfer_functions(scenario.vehicle, k_s[i], b_s[i], 2j * np.pi * f)
        if weighted:
            h_acc = h_acc * np.asarray(wk_response(f))
        label = f"f_ns = {fn[i]:.3g} Hz, ξ_s = {xi[i]:.3g}"
        responses.append((label, np.abs(h_acc), np.abs(h_fdyn)))
        bounce, hop = mode_frequencies_hz(scenario.vehicle, k_s[i])
        modes.append((label, float(bounce), float(hop)))
    title = ("frequency response per unit road displacement"
             + (" (z̈_s W_k-weighted)" if weighted else ""))
    io.save_figure(plots.plot_frequency_response(f, responses, modes=modes, title=title), p)
    return 0


def _settings_differences(a: dict, b: dict) -> list[str]:
    diffs = []
    for section in sorted(set(a) | set(b)):
        for key in sorted(set(a.get(section, {})) | set(b.get(section, {}))):
            va, vb = a.get(section, {}).get(key), b.get(section, {}).get(key)
            if va != vb:
                diffs.append(f"{section}.{key} = {vb!r} (the run has {va!r})")
    return diffs


def _resume_settings(args, given: bool) -> dict:
    """The settings a ``--resume DIR`` run continues with, or a one-line error."""
    from qcm_jax import io, scenario as sc

    folder = Path(args.resume)
    run_file = folder / "run.json"
    if not run_file.exists():
        raise UsageError(f"--resume {folder}: no run.json there (not an optimize output)")
    try:
        saved = json.loads(run_file.read_text())
    except (OSError, ValueError):
        raise UsageError(f"--resume {folder}: run.json is unreadable or corrupt") from None
    version = io.run_meta({}).get("version")
    if saved.get("version") != version:
        raise UsageError(f"--resume {folder}: made by qcm-jax {saved.get('version')}, this is "
                         f"{version}; start a new run")
    saved_settings = sc.check(saved.get("settings", {}))
    if given:
        # The given flags on top of the run's own settings (or of --config): only what the
        # user asked for can differ, not every setting left at its default.
        settings = _settings(args, [_SCENARIO_FLAGS, _SINGLE_ROAD, _OPTIMIZE],
                             base=saved_settings)
        if args.constrained:
            settings["optimize"]["constrained"] = True
        if args.no_polish:
            settings["optimize"]["polish"] = False
        diffs = _settings_differences(saved_settings, settings)
        diffs = [d for d in diffs if not d.startswith("optimize.checkpoint_every")]
        if diffs:
            raise UsageError(f"--resume {folder}: settings differ from the run's: {diffs[0]}"
                             + (f" (and {len(diffs) - 1} more)" if len(diffs) > 1 else ""))
    return saved_settings


def _grid(settings):
    o = settings["optimize"]
    return (o["grid_fn"], o["grid_xi"]) if o["grid_fn"] >= 2 and o["grid_xi"] >= 2 else None


def _cmd_optimize(args) -> int:
    from qcm_jax import io, study
    from qcm_jax.progress import Progress

    settings = _settings(args, [_SCENARIO_FLAGS, _SINGLE_ROAD, _OPTIMIZE])
    if args.constrained:
        settings["optimize"]["constrained"] = True
    if args.no_polish:
        settings["optimize"]["polish"] = False
    given = any(getattr(args, _dest(f[0]), None) is not None
                for f in _SCENARIO_FLAGS + _SINGLE_ROAD + _OPTIMIZE) or bool(args.config)
    if args.resume:
        if args.out and Path(args.out) != Path(args.resume):
            raise UsageError("--resume DIR writes into DIR; leave out --out (or give the same)")
        settings = _resume_settings(args, given)
        out_dir = Path(args.resume)
    else:
        out_dir = Path(args.out) if args.out else None
    _enable_x64(settings)
    problem = study.problem_from_settings(settings)
    from qcm_jax.optimize import validate_problem

    validate_problem(problem)
    if out_dir is not None and not args.resume and _writer():
        io.check_out_dir(out_dir, force=args.force)
    o = settings["optimize"]
    runs = 1 + (settings["simulation"]["seeds"] > 1)
    if out_dir is not None and _writer():
        out_dir = io.prepare_out_dir(out_dir, force=True) if args.resume else \
            io.prepare_out_dir(out_dir, force=args.force)
        meta = io.run_meta(settings, seeds=list(map(int, study.sc_lib.road_seeds(settings))),
                           command=[PROG, *sys.argv[1:]])
        meta["command_name"] = "optimize"
        meta["status"] = "running"
        if not (out_dir / "run.json").exists() or not args.resume:
            io.write_json(out_dir / "run.json", meta)
    with Progress(o["generations"] * runs, "optimize", enabled=_progress_enabled(args)) as bar:
        summary = study.optimize_study(
            settings, out_dir if _writer() else None, resume=bool(args.resume),
            grid=None if args.no_grid else _grid(settings), figures=not args.no_figures,
            progress=bar.update, command=[PROG, *sys.argv[1:]],
        )
    if not args.quiet and _writer():
        r = summary["recommended"]
        hv = summary["hypervolume"]
        print(f"# {summary['front_points']} Pareto designs in {summary['seconds']:.1f} s; "
              + (f"hypervolume {hv['hv_ratio_to_grid']:.4f} of the dense grid's; "
                 if "hv_ratio_to_grid" in hv else "")
              + f"recommended f_ns = {r['f_ns']:.3f} Hz, ξ_s = {r['xi']:.3f}, "
              f"k_s = {r['k_s']:.0f} N/m, b_s = {r['b_s']:.0f} N·s/m")
        from qcm_jax.tables import format_table

        print(format_table(summary["pareto"], ["f_ns", "xi", "k_s", "b_s", "acc_rms",
                                               "fdyn_rms", "safety_margin", "comfort"],
                           max_rows=30, more="all in pareto.csv" if out_dir else "use --out"))
    return 0


def _cmd_reproduce(args) -> int:
    from qcm_jax import io
    from qcm_jax.optimize import validate_problem
    from qcm_jax.progress import Progress
    from qcm_jax.reproduce import reproduce
    from qcm_jax.study import problem_from_settings

    if args.opt_seeds is None and not args.config:
        args.opt_seeds = "8"  # Monte Carlo bands and a robust front by default
    settings = _settings(args, [_SCENARIO_FLAGS, _SINGLE_ROAD, _OPTIMIZE])
    _enable_x64(settings)
    validate_problem(problem_from_settings(settings))
    if _writer():
        io.check_out_dir(args.out, force=args.force)
        out = io.prepare_out_dir(args.out, force=args.force)
    else:
        out = None
    n = settings["simulation"]["seeds"]
    total = 1005 * n + settings["optimize"]["generations"] * 2
    with Progress(total, "reproduce", enabled=_progress_enabled(args)) as bar:
        summary = reproduce(settings, out, progress=bar.update, command=[PROG, *sys.argv[1:]])
    if not args.quiet and _writer():
        r = summary["recommended"]
        print(f"# reproduced the paper into {args.out} in {summary['seconds']:.0f} s: "
              f"recommended f_ns = {r['f_ns']:.3f} Hz, ξ_s = {r['xi']:.3f}, "
              f"k_s = {r['k_s']:.0f} N/m, b_s = {r['b_s']:.0f} N·s/m; see report.md")
    return 0


def _cmd_rerun(args) -> int:
    """Run again what made DIR, from its meta.json, into a new folder."""
    folder = Path(args.dir)
    meta_file = folder / "meta.json"
    try:
        meta = json.loads(meta_file.read_text())
    except FileNotFoundError:
        raise UsageError(f"rerun {folder}: no meta.json there") from None
    except (OSError, ValueError):
        raise UsageError(f"rerun {folder}: meta.json is unreadable or corrupt") from None
    name = meta.get("command_name")
    if name not in ("simulate", "sweep", "optimize", "reproduce"):
        raise UsageError(f"rerun {folder}: meta.json names no rerunnable command ({name!r})")
    out = args.out or f"{folder.as_posix().rstrip('/')}_rerun"
    argv = [name, "--out", out, "--quiet"] + (["--force"] if args.force else [])
    sub_args = build_parser().parse_args(argv)
    sub_args.preset_settings = meta.get("settings", {})
    return int(sub_args.handler(sub_args) or 0)


def _cmd_config(args) -> int:
    from qcm_jax import config, scenario

    settings = _settings(args, [_SCENARIO_FLAGS, _SINGLE_ROAD, _DESIGN, _OPTIMIZE])
    sys.stdout.write(config.format_scenario(settings, scenario.SCHEMA,
                                            header="effective settings (qcm-jax config)"))
    return 0


# ---------------------------------------------------------------------------------------------
# Parser and entry point
# ---------------------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog=PROG, description="Quarter-car suspension simulation and "
                     "optimization in JAX (reproduces and extends the paper's study).")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    p = sub.add_parser("simulate", help="RMS comfort and safety of designs on random roads")
    _add_flags(p, _SCENARIO_FLAGS + _SINGLE_ROAD + _DESIGN)
    _common(p)
    p.add_argument("--json", action="store_true", help="print one JSON document")
    p.set_defaults(handler=_cmd_simulate)

    p = sub.add_parser("road", help="write or plot eq. 15 road profiles")
    _add_flags(p, [f for f in _SCENARIO_FLAGS if f[1] in ("road", "simulation")])
    p.add_argument("--speed", dest="opt_speed", metavar="V", help="speed, m/s (30)")
    p.add_argument("--road-k", dest="opt_road_k", nargs="+", metavar="K",
                   help="one or more K values (2)")
    p.add_argument("--iso-class", dest="opt_iso_class", nargs="+", metavar="C",
                   help="ISO 8608 classes A–H instead of K")
    _common(p, out="FILE.csv")
    p.add_argument("--plot", metavar="FILE.png", help="draw the profiles (paper Fig. 5)")
    p.add_argument("--psd", metavar="FILE.png", help="draw periodograms vs ISO 8608 lines")
    p.set_defaults(handler=_cmd_road)

    p = sub.add_parser("sweep", help="grids of designs × speeds × roads over many road seeds")
    _add_flags(p, _SCENARIO_FLAGS + _SWEEP_AXES)
    p.add_argument("--iso-class", dest="opt_iso_class", nargs="+", metavar="C",
                   help="ISO 8608 classes instead of --road-k")
    _common(p)
    p.add_argument("--no-figures", action="store_true", help="skip all figures")
    p.set_defaults(handler=_cmd_sweep)

    for name, handler, help_ in (
        ("wheel-load", _cmd_wheel_load, "draw F_wheel(t) of one design (paper Fig. 1)"),
        ("response", _cmd_response, "draw |H| of acceleration and tyre force vs frequency"),
    ):
        p = sub.add_parser(name, help=help_)
        _add_flags(p, _SCENARIO_FLAGS + _SINGLE_ROAD + _DESIGN)
        _common(p, out=None)
        p.add_argument("--plot", metavar="FILE.png", required=True, help="the figure to write")
        p.add_argument("--force", action="store_true", help="overwrite an existing figure")
        p.set_defaults(handler=handler)

    p = sub.add_parser("optimize", help="NSGA-II over (f_ns, ξ_s): Pareto front, Table 5")
    _add_flags(p, _SCENARIO_FLAGS + _SINGLE_ROAD + _OPTIMIZE)
    _common(p)
    p.add_argument("--resume", metavar="DIR", help="continue an interrupted run in DIR")
    p.add_argument("--constrained", action="store_true",
                   help="require acc < 0.315 m/s² and F_dyn < 625 N")
    p.add_argument("--no-polish", action="store_true", help="skip the gradient polish")
    p.add_argument("--no-grid", action="store_true", help="skip the reference grid sweep")
    p.add_argument("--no-figures", action="store_true", help="skip all figures")
    p.set_defaults(handler=_cmd_optimize)

    p = sub.add_parser("reproduce", help="the paper end to end: Figs. 5-8, Table 5, report.md")
    _add_flags(p, _SCENARIO_FLAGS + _SINGLE_ROAD + _OPTIMIZE)
    _common(p, out=None)
    p.add_argument("--out", metavar="DIR", default="out/paper", help="output folder (out/paper)")
    p.add_argument("--force", action="store_true", help="allow an existing non-empty --out")
    p.set_defaults(handler=_cmd_reproduce)

    p = sub.add_parser("rerun", help="run again what made DIR (from its meta.json)")
    p.add_argument("dir", metavar="DIR", help="an output folder of simulate/sweep/optimize/…")
    p.add_argument("--out", metavar="NEW", help="where to write (default DIR_rerun)")
    p.add_argument("--force", action="store_true", help="allow an existing non-empty NEW")
    p.set_defaults(handler=_cmd_rerun)

    p = sub.add_parser("config", help="print the effective settings as TOML")
    _add_flags(p, _SCENARIO_FLAGS + _SINGLE_ROAD + _DESIGN + _OPTIMIZE)
    _common(p, out=None)
    p.add_argument("--show", action="store_true", help="print the settings (the default)")
    p.set_defaults(handler=_cmd_config)
    return parser


def main(argv=None) -> int:
    """Entry point of ``qcm-jax``; returns the exit status."""
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        args = build_parser().parse_args(argv)
        if args.command == "config":
            _runtime_flags(args)  # checked like every command's, but nothing is started
        else:
            _setup_runtime(args)
            _compilation_cache()
        return int(args.handler(args) or 0)
    except ValueError as exc:  # bad input of any kind: one line, exit 2
        message = " ".join(str(exc).split())
        print(f"{PROG}: error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130
    except OSError as exc:  # disk full, permissions at write time
        print(f"{PROG}: error: {exc.strerror or exc}: {exc.filename or ''}".rstrip(": "),
              file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
