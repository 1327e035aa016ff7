"""Speed-up of a 40k-simulation sweep on 2 CPU devices and on 2 processes, against 1 of each.

The workload is ``qcm-jax sweep --fn 0:10:401 --xi 0.1:0.9:10 --seeds 10 --no-figures --quiet``:
401 × 10 designs over 10 road seeds = 40,100 simulations of the paper's 8,334 steps (float32,
FOH). Three configurations, each a fresh process (or pair of processes):

* **1 device**: ``--devices 1`` (the default).
* **2 devices**: ``--devices 2``, one process whose CPU is split into 2 XLA devices
  (``qcm_jax.distributed.use_cpu_devices``). jaxlib 0.10.2 on CPU can deadlock when two CPU
  devices of one process compute long loops at once, so every run has a timeout (300 s) and a
  run that exceeds it is killed and recorded as ``"deadlock (timeout)"``.
* **2 processes**: two processes on localhost, ``--coordinator 127.0.0.1:PORT --num-processes 2
  --process-id 0|1`` with ``QCM_JAX_DEVICES=1`` (one device each) and no ``XLA_FLAGS``; the wall
  time runs from starting the first to the exit of the last.

Two measurements of each:

* **whole command**: wall time of the CLI from process start to exit, nothing subtracted
  (interpreter start, imports, distributed start-up, compilation, the simulations, statistics
  and writing sweep.csv / sweep.npz). Minimum of ``--repeats`` runs. Each run's ``sweep.csv`` is
  compared byte for byte with the 1-device one.
* **compute only**: in a fresh process (pair), ``qcm_jax.sweep.run_sweep`` on the same grid,
  called once to compile, then timed ``--repeats`` times (minimum kept; for 2 processes, each
  repeat is the slower process's time). The per-seed arrays are hashed, so their equality
  across configurations is checked too.

Usage::

    python benchmarks/bench_distributed.py          # full run (~3 min), results/distributed.json
    python benchmarks/bench_distributed.py --quick  # 21 × 2 designs × 2 seeds (smoke test)
"""

from __future__ import annotations

import argparse
import filecmp
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as C  # noqa: E402

# (fn start, fn stop, fn count), (xi start, xi stop, xi count), seeds
FULL_GRID = ((0.0, 10.0, 401), (0.1, 0.9, 10), 10)  # 40,100 simulations
QUICK_GRID = ((0.0, 10.0, 21), (0.1, 0.9, 2), 2)  # 84
FULL_TIMEOUT_S = 300.0
QUICK_TIMEOUT_S = 120.0
TARGET_SPEEDUP = 1.8
DEADLOCK = "deadlock (timeout)"


def _grid_args(grid) -> list:
    (f0, f1, nf), (x0, x1, nx), seeds = grid
    return ["--fn", f"{f0:g}:{f1:g}:{nf}", "--xi", f"{x0:g}:{x1:g}:{nx}", "--seeds", str(seeds)]


def _n_simulations(grid) -> int:
    (_, _, nf), (_, _, nx), seeds = grid
    return nf * nx * seeds


def _env(devices_env: int | None) -> dict:
    """A clean environment: no XLA_FLAGS (they could force a device count), no cache."""
    env = {"XLA_FLAGS": None, "QCM_JAX_DEVICES": devices_env, **C.no_cache_env()}
    return env


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


# ---------------------------------------------------------------------------------------------
# The whole command
# ---------------------------------------------------------------------------------------------


def _cli_argv(grid, out: Path, extra=()) -> list:
    return C.qcm_jax_command() + ["sweep", *_grid_args(grid), "--no-figures", "--quiet",
                                  "--out", str(out), "--force", *extra]


def _wait_all(procs: list, deadline: float) -> str | None:
    """Wait for every process until ``deadline`` (perf_counter); kill all on a timeout.
    Returns None when all exited 0, else the status to record."""
    for proc in procs:
        try:
            proc.wait(timeout=max(0.0, deadline - time.perf_counter()))
        except subprocess.TimeoutExpired:
            for p in procs:
                p.kill()
            for p in procs:
                p.wait()
            return DEADLOCK
    failed = [(i, p.returncode) for i, p in enumerate(procs) if p.returncode != 0]
    return f"error (exit codes {failed})" if failed else None


def run_cli(grid, config: str, out: Path, timeout: float) -> dict:
    """One run of the sweep command in ``config`` (``1 device``, ``2 devices``, ``2 processes``)
    writing into ``out``; its wall time and the sha256 of ``sweep.csv``."""
    logs = []
    if config == "2 processes":
        port = C.free_port()
        env = C._environment(_env(1))
        argvs = [_cli_argv(grid, out if pid == 0 else out.with_name(out.name + f"_p{pid}"),
                           ["--coordinator", f"127.0.0.1:{port}", "--num-processes", "2",
                            "--process-id", str(pid)]) for pid in range(2)]
    else:
        devices = {"1 device": 1, "2 devices": 2}[config]
        env = C._environment(_env(None))
        argvs = [_cli_argv(grid, out, ["--devices", str(devices)])]
    t0 = time.perf_counter()
    procs = []
    for argv in argvs:
        log = tempfile.TemporaryFile(mode="w+")
        logs.append(log)
        procs.append(subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, env=env,
                                      cwd=str(C.REPO_DIR)))
    status = _wait_all(procs, t0 + timeout)
    wall = time.perf_counter() - t0
    row = {"config": config, "wall_s": wall if status is None else None,
           "status": status or "ok"}
    if status is None:
        row["sweep_csv_sha256"] = _sha256(out / "sweep.csv")
    else:
        tails = []
        for log in logs:
            log.seek(0)
            tails.append(log.read()[-600:])
        row["log_tail"] = tails
        if status == DEADLOCK:
            row["timeout_s"] = timeout
    for log in logs:
        log.close()
    return row


def run_cli_configs(grid, configs, repeats: int, timeout: float, work: Path) -> list:
    """``repeats`` runs of each configuration (in turn, so that a load change hits them all);
    each run's sweep.csv compared byte for byte with the first 1-device one."""
    runs = {c: [] for c in configs}
    reference = None
    for rep in range(repeats):
        for config in configs:
            out = work / f"{config.replace(' ', '_')}_{rep}"
            row = run_cli(grid, config, out, timeout)
            if row["status"] == "ok":
                if reference is None and config == "1 device":
                    reference = out / "sweep.csv"
                if reference is not None:
                    row["sweep_csv_equal_to_1_device"] = filecmp.cmp(out / "sweep.csv",
                                                                     reference, shallow=False)
            print(f"  cli  {config:<11} run {rep + 1}: {row['status']}"
                  + (f", {row['wall_s']:.2f} s" if row["wall_s"] else "")
                  + (f", sweep.csv == 1 device: {row.get('sweep_csv_equal_to_1_device')}"
                     if "sweep_csv_equal_to_1_device" in row else ""), flush=True)
            runs[config].append(row)
            if row["status"] != "ok":  # a deadlock would cost another full timeout
                break
    rows = []
    for config, rs in runs.items():
        ok = [r for r in rs if r["status"] == "ok"]
        rows.append({
            "config": config,
            "best_wall_s": min(r["wall_s"] for r in ok) if ok else None,
            "status": "ok" if len(ok) == len(rs) else next(r["status"] for r in rs
                                                           if r["status"] != "ok"),
            "sweep_csv_equal_to_1_device": (all(r.get("sweep_csv_equal_to_1_device", False)
                                                for r in ok) if ok else None),
            "runs": rs,
        })
    return rows


# ---------------------------------------------------------------------------------------------
# Compute only (Python API)
# ---------------------------------------------------------------------------------------------

_API_PROBE = """
import hashlib, time
import numpy as np
from qcm_jax import distributed
if {n_processes} > 1:
    distributed.initialize({coordinator!r}, {n_processes}, {process_id})
else:
    distributed.use_cpu_devices({devices})
import jax
from qcm_jax.simulate import Scenario
from qcm_jax.sweep import METRICS, run_sweep
(f0, f1, nf), (x0, x1, nx), n_seeds = {grid!r}
fn, xi, seeds = np.linspace(f0, f1, nf), np.linspace(x0, x1, nx), np.arange(n_seeds)
t0 = time.perf_counter()
result = run_sweep(Scenario(), fn, xi, seeds)
first = time.perf_counter() - t0
times = []
for _ in range({repeats}):
    t0 = time.perf_counter()
    result = run_sweep(Scenario(), fn, xi, seeds)
    times.append(time.perf_counter() - t0)
digest = hashlib.sha256()
for m in METRICS:
    digest.update(np.ascontiguousarray(result.values[m]).tobytes())
digest.update(np.ascontiguousarray(result.status).tobytes())
_report(first_s=first, times_s=times, devices_global=jax.device_count(),
        devices_local=jax.local_device_count(), processes=jax.process_count(),
        values_sha256=digest.hexdigest())
"""


def run_api(grid, config: str, repeats: int, timeout: float) -> dict:
    """Compute-only time of ``run_sweep`` in ``config``, in fresh process(es)."""
    n_processes = 2 if config == "2 processes" else 1
    devices = 2 if config == "2 devices" else 1
    coordinator = f"127.0.0.1:{C.free_port()}"
    env = _env(1 if n_processes > 1 else None)
    procs = [C.spawn_probe(_API_PROBE.format(n_processes=n_processes, coordinator=coordinator,
                                             process_id=pid, devices=devices, grid=grid,
                                             repeats=repeats), env=env)
             for pid in range(n_processes)]
    deadline = time.perf_counter() + timeout
    results = []
    try:
        for proc in procs:
            results.append(C.collect_probe(proc, max(1.0, deadline - time.perf_counter())))
    except subprocess.TimeoutExpired:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
        return {"config": config, "status": DEADLOCK, "timeout_s": timeout}
    except RuntimeError as exc:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
        return {"config": config, "status": f"error: {str(exc)[-600:]}"}
    # a collective step ends when its slowest process ends
    per_repeat = [max(r["times_s"][i] for r in results) for i in range(repeats)]
    return {
        "config": config, "status": "ok", "best_s": min(per_repeat), "times_s": per_repeat,
        "first_s": max(r["first_s"] for r in results),
        "devices_global": results[0]["devices_global"], "processes": results[0]["processes"],
        "values_sha256": results[0]["values_sha256"],
        "values_equal_across_processes": len({r["values_sha256"] for r in results}) == 1,
    }


# ---------------------------------------------------------------------------------------------
# main
# ---------------------------------------------------------------------------------------------


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="tiny grid (smoke test)")
    p.add_argument("--repeats", type=int, default=2,
                   help="CLI runs per configuration (min kept); the API run times 3 repeats")
    p.add_argument("--timeout", type=float, default=None,
                   help=f"per run, s (default {FULL_TIMEOUT_S:.0f}; quick {QUICK_TIMEOUT_S:.0f})")
    p.add_argument("--no-api", action="store_true", help="skip the compute-only runs")
    p.add_argument("--kernel", choices=("auto", "native", "scan"), default=None,
                   help="time-domain kernel of every run (sets QCM_JAX_KERNEL for the child "
                        "processes; default: the library's, auto)")
    p.add_argument("--out", type=Path, default=C.RESULTS_DIR / "distributed.json")
    return p.parse_args(argv)


def _speedups(rows: list, key: str) -> dict:
    by = {r["config"]: r for r in rows}
    base = by.get("1 device", {}).get(key)
    out = {}
    for config in ("2 devices", "2 processes"):
        t = by.get(config, {}).get(key)
        out[config] = base / t if base and t else None
    return out


def main(argv=None) -> dict:
    """Run the CLI and API configurations; print the tables; write the JSON."""
    args = parse_args(argv)
    if args.kernel:
        os.environ["QCM_JAX_KERNEL"] = args.kernel  # every child process inherits it
    grid = QUICK_GRID if args.quick else FULL_GRID
    timeout = args.timeout or (QUICK_TIMEOUT_S if args.quick else FULL_TIMEOUT_S)
    repeats = 1 if args.quick else max(1, args.repeats)
    api_repeats = 1 if args.quick else 3
    configs = ("1 device", "2 devices", "2 processes")
    info = C.machine_info()
    command = "qcm-jax sweep " + " ".join(_grid_args(grid)) + " --no-figures --quiet --out DIR"
    res = {
        "benchmark": "distributed",
        "command": " ".join(["python", "benchmarks/bench_distributed.py",
                             *(sys.argv[1:] if argv is None else argv)]),
        "sweep_command": command, "n_simulations": _n_simulations(grid), "quick": args.quick,
        "machine": info, "load_average_start": C.load_average(), "timeout_s": timeout,
        "target_speedup": TARGET_SPEEDUP,
        "kernel": os.environ.get("QCM_JAX_KERNEL") or "auto",
    }
    print(f"CPU: {info['cpu_model']}, {info['cores']} cores; jax {info['jax']}; load "
          f"{res['load_average_start']}", flush=True)
    print(f"# {command}  ({res['n_simulations']:,} simulations; kernel {res['kernel']})",
          flush=True)
    work = Path(tempfile.mkdtemp(prefix="qcm-jax-distributed-"))
    t_all = time.perf_counter()
    try:
        res["cli"] = run_cli_configs(grid, configs, repeats, timeout, work)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    res["cli_speedup"] = _speedups(res["cli"], "best_wall_s")
    if not args.no_api:
        res["api"] = []
        for config in configs:
            row = run_api(grid, config, api_repeats, timeout)
            print(f"  api  {config:<11}: {row['status']}"
                  + (f", best {row['best_s']:.3f} s (first {row['first_s']:.2f} s)"
                     if row["status"] == "ok" else ""), flush=True)
            res["api"].append(row)
        ok = [r for r in res["api"] if r["status"] == "ok"]
        res["api_values_equal"] = (len({r["values_sha256"] for r in ok}) == 1
                                   and all(r["values_equal_across_processes"] for r in ok))
        res["api_speedup"] = _speedups(res["api"], "best_s")
    res["benchmark_wall_s"] = time.perf_counter() - t_all
    res["load_average_end"] = C.load_average()

    api = {r["config"]: r for r in res.get("api", [])}
    rows = []
    for r in res["cli"]:
        a = api.get(r["config"], {})
        rows.append([r["config"], r["status"], r["best_wall_s"],
                     res["cli_speedup"].get(r["config"], 1.0 if r["config"] == "1 device"
                                            else None),
                     str(r["sweep_csv_equal_to_1_device"]), a.get("best_s"),
                     res.get("api_speedup", {}).get(r["config"],
                                                    1.0 if a.get("best_s") else None)])
    print(C.table(["config", "status", "whole command s", "speed-up", "sweep.csv == 1 device",
                   "compute-only s", "speed-up"], rows))
    C.write_json(args.out, res)
    print(f"wrote {args.out}")
    return res


if __name__ == "__main__":
    main()
