"""The commands: each parses its settings, validates, delegates to the library, writes."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from qcm_jax.errors import input_errors
from qcm_jax.cli._args import (
    PROG,
    UsageError,
    _SCENARIO_FLAGS,
    _SINGLE_ROAD,
    _DESIGN,
    _SWEEP_AXES,
    _OPTIMIZE,
    _dest,
    _settings,
    _enable_x64,
    _writer,
    _progress_enabled,
    _scenario_text,
    _check_out_file,
    _class_ks,
    _class_letters,
    _settings_differences,
    _whole,
)


# ---------------------------------------------------------------------------------------------
# Commands
# ---------------------------------------------------------------------------------------------


def _n_designs(settings) -> int:
    """The designs ``sc.design_grid`` will build, counted before building them."""
    d = settings["design"]
    return len(d["ks"]) * len(d["bs"]) if d["ks"] or d["bs"] else len(d["fn"]) * len(d["xi"])


def _check_simulation_sizes(settings, scenario) -> int:
    """The sizes simulate-like commands fix (qcm_jax.limits), checked before the designs,
    seeds or roads exist; returns the number of simulations."""
    from qcm_jax import limits

    s = settings["simulation"]
    limits.check_seed_range(s["seed"], s["seeds"])
    limits.check_simulation(scenario, s["seeds"], _n_designs(settings), method=s["method"])
    return s["seeds"] * _n_designs(settings)


def _check_optimize_sizes(settings, grid, problem) -> None:
    """optimize's sizes (qcm_jax.limits): the population over every road of every load case
    (the slowest speed's roads are the longest), the grid sweep."""
    import math

    from qcm_jax import cases, limits

    s, o = settings["simulation"], settings["optimize"]
    limits.check_seed_range(s["seed"], s["seeds"])
    n_cases = math.prod(len(values) for _, values in problem.cases)
    limits.check_count("load cases", n_cases, limit=1 << 16,
                       hint="give fewer values to --load")
    slowest = min((cases.case_scenario(problem.scenario, c)
                   for c in cases.case_grid(problem.cases)), key=lambda sc: sc.speed)
    limits.check_optimization(slowest, o["pop"], o["generations"], s["seeds"] * n_cases,
                              grid, method=s["method"])


def _cmd_simulate(args) -> int:
    from qcm_jax import files, limits, metadata, scenario as sc, serialize, tables
    from qcm_jax.csv_writer import write_csv
    from qcm_jax.progress import Progress
    from qcm_jax.road import road_k
    from qcm_jax.simulate import kernel_name, simulate, validate_scenario
    from qcm_jax.vehicle import validate_design

    settings = _settings(args, [_SCENARIO_FLAGS, _SINGLE_ROAD, _DESIGN])
    dtype = _enable_x64(settings)
    with input_errors():
        scenario = sc.build_scenario(settings)
        limits.check_simulation_table(_check_simulation_sizes(settings, scenario))
        fn, xi, k_s, b_s = sc.design_grid(settings)
        seeds = sc.road_seeds(settings)
        validate_design(k_s, b_s)
        validate_scenario(scenario, k_s)
        if args.out and _writer():
            files.check_out_dir(args.out, force=args.force)
    method = settings["simulation"]["method"]
    total = len(k_s) * len(seeds)
    with Progress(total, "simulate", enabled=_progress_enabled(args)) as bar:
        metrics = simulate(scenario, k_s, b_s, seeds, method=method, dtype=dtype,
                           on_chunk=bar.update)
    columns = tables.simulation_columns(
        metrics, fn, xi, k_s, b_s, seeds, speed=scenario.speed, road_k=road_k(scenario.road),
        static_force=scenario.vehicle.static_load,
    )
    meta = metadata.run_meta(settings, kernel=kernel_name(method), seeds=seeds.tolist(),
                             command=[PROG, *sys.argv[1:]])
    meta["command_name"] = "simulate"
    if args.out and _writer():
        out = files.prepare_out_dir(args.out, force=args.force)
        write_csv(out / "results.csv", columns)
        serialize.write_json(out / "results.json",
                             {"results": serialize.Records(columns), "meta": meta})
        serialize.write_json(out / "meta.json", meta)
    if not _writer():
        return 0
    if args.json:
        print(serialize.json_text({"results": serialize.Records(columns), "meta": meta},
                                  one_line=True))
    elif not args.quiet:
        print(f"# {_scenario_text(settings, scenario)}, method = {method}")
        print(tables.format_table(columns, ["f_ns", "xi", "k_s", "b_s", "seed", "acc_rms",
                                            "fdyn_rms", "travel_rms", "safety_margin",
                                            "comfort", "safe", "status"],
                                  more=(f"all in {Path(args.out) / 'results.csv'}" if args.out
                                        else "write them all with --out DIR or --json")))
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
    from qcm_jax import descriptors, files, limits, scenario as sc
    from qcm_jax.csv_writer import write_csv
    from qcm_jax.road import validate_road

    road_flags = [f for f in _SCENARIO_FLAGS if f[1] in ("road", "simulation")]
    road_flags += [("--speed", "simulation", "speed", "scalar", "")]
    road_flags += [("--road-k", "sweep", "road_k", "list", "")]
    classes = _class_letters(args)
    settings = _settings(args, [road_flags])
    if classes:
        settings["road"]["iso_class"] = ",".join(classes)
    dtype = _enable_x64(settings)
    with input_errors():
        sc.check_road_file(settings)
        measured = bool(settings["road"]["file"])
        roads = None if measured else [(label, k) for label, k, _ in _road_ks(settings)]
        base = sc.build_scenario({**settings, "road": {**settings["road"], "iso_class": ""}})
        n_seeds = settings["simulation"]["seeds"]
        limits.check_seed_range(settings["simulation"]["seed"], n_seeds)
        limits.check_road_output(base.road, base.speed, base.dt,
                                 (1 if measured else len(roads)) * n_seeds)
        seeds = sc.road_seeds(settings)
        validate_road(base.road, base.speed, base.dt)
    outputs = [p for p in (args.out, args.plot, args.psd) if p]
    for path in outputs:
        _check_out_file(path, args.force)
    sets = descriptors.road_sets(base, seeds, roads, dtype=dtype)
    x, length = sets[0].x, float(sets[0].x[-1])
    columns = {"x": x}
    for rs in sets:
        for j, seed in enumerate(rs.seeds):
            one = len(sets) == 1 and len(rs.seeds) == 1
            columns["h" if one else f"h_k{rs.k:g}_seed{seed}"] = rs.heights[j]
    if measured:
        title = f"measured road {sets[0].label}, {length:.6g} m at v = {base.speed:g} m/s"
    else:
        title = (f"eq. 15 roads, L = {length:.6g} m, n = 1/L … {base.road.n_max:g} cycles/m, "
                 f"w = {base.road.waviness:g}, seed{'s' if len(seeds) > 1 else ''} {seeds[0]}"
                 + (f"…{seeds[-1]}" if len(seeds) > 1 else ""))
    if args.out:  # x and h: the file --road-file reads back to the same numbers
        write_csv(args.out, columns, float_format="%.17g")
    if args.plot or args.psd:
        from qcm_jax import plots

        if args.plot:
            files.save_figure(plots.plot_road_sets(sets, title=title), args.plot)
        if args.psd:
            files.save_figure(plots.plot_road_set_psds(sets, title=title), args.psd)
    rows = [{"road": rs.label, "k": rs.k, "seed": None if measured else int(seed),
             **d.as_dict()} for rs in sets for seed, d in zip(rs.seeds, rs.descriptors)]
    if args.json:
        print(json.dumps({"roads": rows, "speed": base.speed, "dt": base.dt,
                          "settings": settings}, allow_nan=False))
    elif not args.quiet and not outputs:
        def num(value, scale=1.0):  # None: not computable on so short a road
            return "n/a" if value is None else f"{value * scale:.3g}"

        for r in rows[:40]:
            seed = "" if r["seed"] is None else f", seed {r['seed']}"
            print(f"{r['road']}{seed}: IRI {num(r['iri_m_per_km'])} m/km, ISO 8608 fit "
                  f"G_d(n0) = {num(r['gd_n0_m3'])} m³, w = {num(r['waviness'])} (class "
                  f"{r['iso_class'] or 'n/a'}), RMS height {num(r['rms_height_m'], 1e3)} mm "
                  f"over {r['length_m']:.6g} m")
        if len(rows) > 40:
            print(f"# … {len(rows) - 40} more roads (use --json)")
    return 0


def _cmd_sweep(args) -> int:
    from qcm_jax import criteria, files, limits, metadata, scenario as sc, serialize
    from qcm_jax.csv_writer import write_csv
    from qcm_jax.progress import Progress
    from qcm_jax.simulate import kernel_name
    from qcm_jax.sweep import (CHECKPOINT_DIR, check_sizes, remove_checkpoint, run_sweep,
                               summary_columns, to_npz_arrays)
    from qcm_jax.tables import format_table

    block_size = _whole("--checkpoint-every", args.checkpoint_every, 1)
    if args.resume:  # the settings the checkpoint was made with, the given flags checked
        settings, no_figures, block_size = _sweep_resume(args, block_size)
        out_dir = args.resume
    else:
        class_ks = _class_ks(args)
        settings = _settings(args, [_SCENARIO_FLAGS, _SWEEP_AXES])
        if class_ks:
            settings["sweep"]["road_k"] = class_ks
            sc.check_road_file(settings)  # ISO classes are K values: none with a road file
        no_figures, out_dir = args.no_figures, args.out
    dtype = _enable_x64(settings)
    with input_errors():
        scenario = sc.build_scenario(settings)
        sw = settings["sweep"]
        n_seeds = settings["simulation"]["seeds"]
        limits.check_seed_range(settings["simulation"]["seed"], n_seeds)
        check_sizes(scenario, len(sw["fn"]), len(sw["xi"]), n_seeds,
                    sw["speed"] or [scenario.speed], len(sw["road_k"]) or 1,
                    method=settings["simulation"]["method"])
        seeds = sc.road_seeds(settings)
        n_total = (len(sw["speed"]) or 1) * (len(sw["road_k"]) or 1) * len(seeds) \
            * len(sw["fn"]) * len(sw["xi"])
        if out_dir and _writer():
            files.check_out_dir(out_dir, force=args.force or bool(args.resume))
    checkpoint = None
    if out_dir and _writer():  # the folder holds the checkpoint from the start
        out = files.prepare_out_dir(out_dir, force=args.force or bool(args.resume))
        checkpoint = out / CHECKPOINT_DIR
    with Progress(n_total, "sweep", enabled=_progress_enabled(args)) as bar:
        result = run_sweep(scenario, sw["fn"], sw["xi"], seeds, speeds=sw["speed"] or None,
                           road_ks=sw["road_k"] or None,
                           method=settings["simulation"]["method"], dtype=dtype,
                           on_chunk=bar.update, checkpoint=checkpoint,
                           resume=bool(args.resume), block_size=block_size,
                           info={"settings": settings, "no_figures": no_figures})
    columns = summary_columns(result)
    failed = int((result.status != 0).sum())
    if out_dir and _writer():
        write_csv(out / "sweep.csv", columns)
        serialize.write_npz(out / "sweep.npz", **to_npz_arrays(result))
        meta = metadata.run_meta(settings, kernel=kernel_name(settings["simulation"]["method"]),
                                 seeds=seeds.tolist(), command=[PROG, *sys.argv[1:]])
        meta["command_name"] = "sweep"
        meta["failed_simulations"] = failed
        if not no_figures:
            from qcm_jax import plots

            for name, fig in plots.sweep_figures(
                    result, road_length=settings["road"]["length"],
                    fdyn_limit=criteria.safety_limit(scenario.vehicle.static_load)):
                files.save_figure(fig, out / name)
        serialize.write_json(out / "meta.json", meta)
        remove_checkpoint(checkpoint)  # finished: the outputs hold everything
    if not args.quiet and _writer():
        print(f"# sweep: {n_total:,} simulations, {failed} failed; "
              f"{_scenario_text(settings, scenario)}")
        print(format_table(columns, ["f_ns", "xi", "speed", "road_k", "acc_rms_mean",
                                     "acc_rms_std", "fdyn_rms_mean", "fdyn_rms_std"],
                           max_rows=20, more="all in sweep.csv" if out_dir else "use --out DIR"))
    return 0


def _sweep_resume(args, block_size: int | None) -> tuple[dict, bool, int]:
    """(settings, no figures, block size) that ``sweep --resume DIR`` continues with, read
    from DIR's checkpoint; given flags must agree with them. Otherwise a one-line error."""
    import copy

    import jax

    from qcm_jax import scenario as sc
    from qcm_jax.sweep import CHECKPOINT_DIR, read_checkpoint_header

    folder = Path(args.resume)
    if args.out and Path(args.out) != folder:
        raise UsageError("--resume DIR writes into DIR; leave out --out (or give the same)")
    if jax.process_count() > 1:  # every process would have to read the same blocks
        raise UsageError("--resume: runs in one process only (leave out --coordinator)")
    if not (folder / CHECKPOINT_DIR).is_dir():
        done = (folder / "meta.json").exists() and (folder / "sweep.csv").exists()
        raise UsageError(f"--resume {folder}: " + (
            "the sweep there is finished, nothing to resume" if done else
            f"no sweep checkpoint there ({CHECKPOINT_DIR}/ missing); start the sweep anew"))
    header = read_checkpoint_header(folder / CHECKPOINT_DIR)  # CheckpointError: one line
    info = header.get("info") or {}
    with input_errors():
        saved = sc.check(info.get("settings") or {})
    class_ks = _class_ks(args)
    given = any(getattr(args, _dest(f[0]), None) is not None
                for f in _SCENARIO_FLAGS + _SWEEP_AXES) or bool(args.config) or bool(class_ks)
    if given:
        settings = _settings(args, [_SCENARIO_FLAGS, _SWEEP_AXES], base=copy.deepcopy(saved))
        if class_ks:
            settings["sweep"]["road_k"] = class_ks
        diffs = _settings_differences(saved, settings)
        if diffs:
            raise UsageError(f"--resume {folder}: settings differ from the run's: {diffs[0]}"
                             + (f" (and {len(diffs) - 1} more)" if len(diffs) > 1 else ""))
    if block_size is not None and block_size != header.get("block_size"):
        raise UsageError(f"--checkpoint-every = {block_size}: the run in {folder} checkpoints "
                         f"every {header.get('block_size')} simulations; leave it out")
    return saved, bool(info.get("no_figures")) or args.no_figures, int(header["block_size"])


def _cmd_wheel_load(args) -> int:
    from qcm_jax import files, limits, plots, scenario as sc
    from qcm_jax.simulate import trajectories, validate_scenario
    from qcm_jax.vehicle import validate_design

    settings = _settings(args, [_SCENARIO_FLAGS, _SINGLE_ROAD, _DESIGN])
    dtype = _enable_x64(settings)
    with input_errors():
        scenario = sc.build_scenario(settings)
        if _n_designs(settings) != 1:
            raise UsageError(f"wheel-load: draws one design, got {_n_designs(settings):,} "
                             "(give one --fn/--xi)")
        limits.check_seed_range(settings["simulation"]["seed"], 1)
        limits.check_trajectory(scenario)
        fn, xi, k_s, b_s = sc.design_grid(settings)
        validate_design(k_s, b_s)
        validate_scenario(scenario, k_s)
        p = _check_out_file(args.plot, args.force)
        seed = int(sc.road_seeds(settings)[0])
    t, _h, y = trajectories(scenario, k_s, b_s, [seed], dtype=dtype)  # y[..., 1]: F_dyn
    title = (f"{plots.design_label(fn[0], xi[0], k_s[0], b_s[0])}; "
             f"{_scenario_text(settings, scenario)}, seed {seed}")
    files.save_figure(plots.plot_wheel_load(t, y[0, 0, :, 1], scenario.vehicle.static_load,
                                            title=title), p)
    return 0


def _cmd_response(args) -> int:
    from qcm_jax import files, limits, plots, scenario as sc
    from qcm_jax.spectral import frequency_responses
    from qcm_jax.vehicle import validate_design

    settings = _settings(args, [_SCENARIO_FLAGS, _SINGLE_ROAD, _DESIGN])
    if settings["road"]["file"]:
        raise UsageError(f"--road-file {settings['road']['file']}: response draws the "
                         "frequency responses |H(f)|, which no road changes; drive the road "
                         "with simulate or wheel-load")
    with input_errors():
        scenario = sc.build_scenario(settings)
        limits.check_response(_n_designs(settings))
        fn, xi, k_s, b_s = sc.design_grid(settings)
        validate_design(k_s, b_s)
        p = _check_out_file(args.plot, args.force)
    weighted = settings["simulation"]["comfort"] == "weighted"
    responses = frequency_responses(scenario.vehicle, k_s, b_s, weighted=weighted)
    files.save_figure(plots.plot_design_responses(responses, fn, xi, weighted=weighted), p)
    return 0


def _resume_settings(args, given: bool) -> dict:
    """The settings a ``--resume DIR`` run continues with, or a one-line error."""
    from qcm_jax import scenario as sc
    from qcm_jax.metadata import project_version

    folder = Path(args.resume)
    run_file = folder / "run.json"
    if not run_file.exists():
        raise UsageError(f"--resume {folder}: no run.json there (not an optimize output)")
    try:
        saved = json.loads(run_file.read_text())
    except (OSError, ValueError):
        raise UsageError(f"--resume {folder}: run.json is unreadable or corrupt") from None
    version, made_by = project_version(), saved.get("qcm_jax_version")
    if made_by != version and not args.allow_other_version:
        # Another version may draw other numbers from the same checkpoint: not the same run.
        raise UsageError(f"--resume {folder}: made by qcm-jax {made_by or '(unknown version)'}, "
                         f"this is qcm-jax {version}; start a new run, or resume anyway with "
                         "--allow-other-version")
    saved_settings = sc.check(saved.get("settings", {}))
    if given:
        # The given flags on top of the run's own settings (or of --config): only what the
        # user asked for can differ, not every setting left at its default.
        settings = _settings(args, [_SCENARIO_FLAGS, _SINGLE_ROAD, _DESIGN, _OPTIMIZE],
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


def _cmd_optimize(args) -> int:
    from qcm_jax import files, serialize, study
    from qcm_jax.metadata import run_meta
    from qcm_jax.simulate import kernel_name
    from qcm_jax.design import VEHICLE_VARIABLES
    from qcm_jax.optimize import METRICS
    from qcm_jax.progress import Progress

    settings = _settings(args, [_SCENARIO_FLAGS, _SINGLE_ROAD, _DESIGN, _OPTIMIZE])
    if args.constrained:
        settings["optimize"]["constrained"] = True
    if args.no_polish:
        settings["optimize"]["polish"] = False
    if args.no_grid:
        settings["optimize"]["grid_fn"] = settings["optimize"]["grid_xi"] = 0
    given = any(getattr(args, _dest(f[0]), None) is not None
                for f in _SCENARIO_FLAGS + _SINGLE_ROAD + _DESIGN + _OPTIMIZE) or bool(args.config)
    if args.resume:
        if args.out and Path(args.out) != Path(args.resume):
            raise UsageError("--resume DIR writes into DIR; leave out --out (or give the same)")
        settings = _resume_settings(args, given)
        out_dir = Path(args.resume)
    else:
        out_dir = Path(args.out) if args.out else None
    _enable_x64(settings)
    from qcm_jax.optimize import validate_problem

    with input_errors():
        problem = study.problem_from_settings(settings)
        grid = None if args.no_grid else study.reference_grid(settings)
        _check_optimize_sizes(settings, grid, problem)
        validate_problem(problem)
        if out_dir is not None and not args.resume and _writer():
            files.check_out_dir(out_dir, force=args.force)
    o = settings["optimize"]
    runs = 1 + study.runs_one_road(settings, figures=not args.no_figures)
    if out_dir is not None and _writer():
        out_dir = files.prepare_out_dir(out_dir, force=True) if args.resume else \
            files.prepare_out_dir(out_dir, force=args.force)
        meta = run_meta(settings, seeds=list(map(int, study.sc_lib.road_seeds(settings))),
                        kernel=kernel_name(settings["simulation"]["method"]),
                        command=[PROG, *sys.argv[1:]])
        meta["command_name"] = "optimize"
        meta["status"] = "running"
        if not (out_dir / "run.json").exists() or not args.resume:
            serialize.write_json(out_dir / "run.json", meta)
    with Progress(o["generations"] * runs, "optimize", enabled=_progress_enabled(args)) as bar:
        summary = study.optimize_study(
            settings, out_dir if _writer() else None, resume=bool(args.resume),
            grid=grid, figures=not args.no_figures,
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

        pareto = summary["pareto"]
        shown = ["f_ns", "xi", "k_s", "b_s"] + [c for c in pareto if c in (
            VEHICLE_VARIABLES)] + [
            c for c in pareto if c in METRICS] + ["safety_margin", "comfort"]
        print(format_table(pareto, shown, max_rows=30,
                           more="all in pareto.csv" if out_dir else "use --out"))
    return 0


def _cmd_reproduce(args) -> int:
    from qcm_jax import files
    from qcm_jax.optimize import validate_problem
    from qcm_jax.progress import Progress
    from qcm_jax.reproduce import reproduce
    from qcm_jax.study import problem_from_settings, reference_grid
    from qcm_jax.sweep import check_grid_size

    if args.opt_seeds is None and not args.config:
        args.opt_seeds = "8"  # Monte Carlo bands and a robust front by default
    settings = _settings(args, [_SCENARIO_FLAGS, _SINGLE_ROAD, _OPTIMIZE])
    _enable_x64(settings)
    with input_errors():
        problem = problem_from_settings(settings)
        _check_optimize_sizes(settings, reference_grid(settings), problem)
        check_grid_size(1005 * settings["simulation"]["seeds"], settings["simulation"]["seeds"])
        validate_problem(problem)
        if _writer():
            files.check_out_dir(args.out, force=args.force)
    if _writer():
        out = files.prepare_out_dir(args.out, force=args.force)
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
    # Output-only flags are not settings; take them from the recorded command line.
    recorded = [str(a) for a in (meta.get("command") or [])]
    argv += [f for f in ("--no-figures", "--no-grid") if f in recorded]
    from qcm_jax.cli import build_parser

    sub_args = build_parser().parse_args(argv)
    sub_args.preset_settings = meta.get("settings", {})
    return int(sub_args.handler(sub_args) or 0)


def _cmd_config(args) -> int:
    from qcm_jax import config, scenario

    settings = _settings(args, [_SCENARIO_FLAGS, _SINGLE_ROAD, _DESIGN, _OPTIMIZE])
    # The checks across fields (fn_min < fn_max, dt against the wheel hop, ...) that every
    # other command makes, so that what config prints is something they would accept.
    from qcm_jax.optimize import validate_problem
    from qcm_jax.study import problem_from_settings, reference_grid

    with input_errors():
        problem = problem_from_settings(settings)
        _check_optimize_sizes(settings, reference_grid(settings), problem)
        validate_problem(problem)
    sys.stdout.write(config.format_scenario(settings, scenario.SCHEMA,
                                            header="effective settings (qcm-jax config)"))
    return 0
