"""Wall time of ``qcm-jax reproduce`` (the paper end to end), cold and warm, and per stage.

Each run is a fresh process running ``qcm-jax reproduce --out DIR --force --quiet`` (the
console script beside this Python, else ``python -m qcm_jax``), timed from start to exit:

* **cold**: an empty persistent compilation cache in a new temporary folder
  (``JAX_COMPILATION_CACHE_DIR``, with ``JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS = 0`` and
  ``JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES = 0`` so that every program is stored); this run
  compiles everything and fills the cache;
* **warm**: a second process with the same cache folder (compilation becomes cache reads);
* **no cache**: no compilation cache at all (the variables removed).

Every run also reports ``summary.json``'s ``seconds`` (the time inside ``reproduce()``; the
rest of the wall time is interpreter start, imports and argument handling). ``summary.json``
gives only the total, so one more process (unless ``--no-stages``) runs the same command
through ``qcm_jax.cli.main``, cold (its own empty cache), with timers wrapped around the
stages it calls: the Fig. 5 roads, the Figs. 6–7 sweep, NSGA-II (both fronts), front
re-evaluation, the reference grid, the gradient polish, the Table 5 conditions (ours and
the paper's), the figures and the report. A stage's time includes the compilation it
triggers; its "own" time excludes the stages it calls (the reference grid calls "evaluate
fronts", ``optimize_study`` calls most of them), so own times add up to the total.

Usage::

    python benchmarks/bench_reproduce.py           # full run (~4 min), results/reproduce.json
    python benchmarks/bench_reproduce.py --quick   # --generations 5 --pop 16 --seeds 2
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as C  # noqa: E402

QUICK_ARGS = ("--generations", "5", "--pop", "16", "--seeds", "2")
TARGET_COLD_S = 120.0

# (label, module, attribute): the functions ``reproduce`` and ``optimize_study`` look up at call
# time, so that wrapping the module attribute times every call of the stage.
STAGES = (
    ("fig5 roads", "qcm_jax.reproduce", "_roads_figure"),
    ("figs6-7 sweep (201 x 5 designs x seeds)", "qcm_jax.reproduce", "run_sweep"),
    ("optimize_study (own: selection, Table 5, CSV)", "qcm_jax.study", "optimize_study"),
    ("  nsga2 run (robust, then one road)", "qcm_jax.study", "run_nsga"),
    ("  evaluate fronts", "qcm_jax.study", "evaluate_front"),
    ("  reference grid (300 x 160)", "qcm_jax.study", "grid_front"),
    ("  gradient polish", "qcm_jax.study", "pareto_polish"),
    ("  fig8 pareto figure", "qcm_jax.study", "_pareto_figure"),
    ("table5 conditions (ours, then the paper's)", "qcm_jax.selection", "evaluate_conditions"),
    ("report.md", "qcm_jax.reproduce", "_report"),
)

_STAGE_PROBE = """
import importlib, time
STAGES = {stages!r}
totals = {{}}
stack = []  # [label, seconds spent in wrapped callees] of the stages now running
def _wrap(label, fn):
    def timed(*args, **kwargs):
        stack.append([label, 0.0])
        t0 = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            dt = time.perf_counter() - t0
            _, inner = stack.pop()
            if stack:
                stack[-1][1] += dt
            calls, total, self_s = totals.get(label, (0, 0.0, 0.0))
            totals[label] = (calls + 1, total + dt, self_s + dt - inner)
    return timed
t_import = time.perf_counter()
from qcm_jax import cli
for label, module, name in STAGES:
    mod = importlib.import_module(module)
    setattr(mod, name, _wrap(label, getattr(mod, name)))
t_import = time.perf_counter() - t_import
t0 = time.perf_counter()
rc = cli.main({argv!r})
total = time.perf_counter() - t0
_report(rc=rc, import_s=t_import, main_s=total,
        stages={{k: {{"calls": c, "seconds": t, "self_seconds": s}}
                 for k, (c, t, s) in totals.items()}})
"""


def _summary_seconds(out: Path) -> float | None:
    try:
        return float(json.loads((out / "summary.json").read_text())["seconds"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def run_once(args: list, env: dict, timeout: float) -> dict:
    """One cold process of ``qcm-jax reproduce`` into a new folder: wall and in-run seconds."""
    with tempfile.TemporaryDirectory(prefix="qcm-jax-reproduce-") as out:
        argv = C.qcm_jax_command() + ["reproduce", "--out", out, "--force", "--quiet", *args]
        wall = C.time_command(argv, env=env, timeout=timeout)
        inner = _summary_seconds(Path(out))
    return {"wall_s": wall, "summary_seconds": inner,
            "outside_reproduce_s": None if inner is None else wall - inner}


def run_stages(args: list, env: dict, timeout: float) -> dict:
    """Per-stage seconds of one in-process ``cli.main(["reproduce", ...])`` (see module doc)."""
    with tempfile.TemporaryDirectory(prefix="qcm-jax-reproduce-") as out:
        argv = ["reproduce", "--out", out, "--force", "--quiet", *args]
        res = C.run_probe(_STAGE_PROBE.format(stages=STAGES, argv=argv), env=env,
                          timeout=timeout)
        res["summary_seconds"] = _summary_seconds(Path(out))
    if res.get("rc") != 0:
        raise RuntimeError(f"reproduce exited {res.get('rc')} in the stage probe")
    # every wrapped call's own time (callees that are stages excluded) sums to the time
    # inside stages, so the rest of cli.main is figures 6-7, CSV/NPZ/JSON writing and setup
    res["other_s"] = res["main_s"] - sum(v["self_seconds"] for v in res["stages"].values())
    return res


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true",
                   help="smoke test: " + " ".join(QUICK_ARGS))
    p.add_argument("--no-stages", action="store_true", help="skip the per-stage run")
    p.add_argument("--timeout", type=float, default=600.0, help="per run, s")
    p.add_argument("--out", type=Path, default=C.RESULTS_DIR / "reproduce.json")
    return p.parse_args(argv)


def main(argv=None) -> dict:
    """Time the cold, warm and no-cache runs (and the stages); print, write the JSON."""
    args = parse_args(argv)
    extra = list(QUICK_ARGS) if args.quick else []
    info = C.machine_info()
    res = {
        "benchmark": "reproduce",
        "command": " ".join(["python", "benchmarks/bench_reproduce.py",
                             *(sys.argv[1:] if argv is None else argv)]),
        "reproduce_command": "qcm-jax reproduce --out DIR --force --quiet " + " ".join(extra),
        "quick": args.quick, "machine": info, "load_average_start": C.load_average(),
        "target_cold_s": TARGET_COLD_S,
    }
    print(f"CPU: {info['cpu_model']}, {info['cores']} cores; jax {info['jax']}; load "
          f"{res['load_average_start']}", flush=True)
    print(f"# {res['reproduce_command']}", flush=True)
    t_all = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="qcm-jax-cache-") as cache:
        env = C.persistent_cache_env(cache)
        res["cold"] = run_once(extra, env, args.timeout)
        res["cache_files"] = sum(1 for p in Path(cache).rglob("*") if p.is_file())
        res["cache_mib"] = sum(p.stat().st_size for p in Path(cache).rglob("*")
                               if p.is_file()) / 2**20
        res["warm"] = run_once(extra, env, args.timeout)
    if not args.no_stages:  # cold too, with its own empty cache: where the cold minute goes
        with tempfile.TemporaryDirectory(prefix="qcm-jax-cache-") as cache:
            res["stages_cold"] = run_stages(extra, C.persistent_cache_env(cache), args.timeout)
    # No cache at all: JAX's variables unset and the CLI's own cache (~/.cache/qcm_jax/xla,
    # which earlier runs fill) switched off too.
    res["no_cache"] = run_once(extra, {**C.no_cache_env(), "QCM_JAX_CACHE_DIR": "off"},
                               args.timeout)
    res["cold_target_met"] = res["cold"]["wall_s"] <= TARGET_COLD_S
    res["warm_over_cold"] = res["warm"]["wall_s"] / res["cold"]["wall_s"]
    res["benchmark_wall_s"] = time.perf_counter() - t_all
    res["load_average_end"] = C.load_average()

    rows = [[name, res[key]["wall_s"], res[key]["summary_seconds"],
             res[key]["outside_reproduce_s"]]
            for name, key in (("cold (empty persistent cache, fills it)", "cold"),
                              ("warm (same cache, second process)", "warm"),
                              ("no compilation cache", "no_cache"))]
    print(C.table(["run", "wall s", "summary.json seconds", "outside reproduce() s"], rows))
    print(f"cache: {res['cache_files']} files, {res['cache_mib']:.1f} MiB; cold target "
          f"≤ {TARGET_COLD_S:.0f} s {'met' if res['cold_target_met'] else 'MISSED'}")
    if "stages_cold" in res:
        st = res["stages_cold"]
        rows = [[label, st["stages"].get(label, {}).get("calls", 0),
                 st["stages"].get(label, {}).get("self_seconds"),
                 st["stages"].get(label, {}).get("seconds")] for label, *_ in STAGES]
        rows.append(["other (figs 6-7, CSV/NPZ/JSON, setup)", "", st["other_s"], ""])
        rows.append(["total inside cli.main", "", st["main_s"], ""])
        print(C.table(["stage (cold, empty cache)", "calls", "own s", "incl. callees s"],
                      rows))
    C.write_json(args.out, res)
    print(f"wrote {args.out}")
    return res


if __name__ == "__main__":
    main()
