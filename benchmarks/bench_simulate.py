"""Throughput of the paper's workload: qcm_jax against scipy's lsim, a numpy loop and spectral.

The workload is the paper's (§3): L = 250 m, v = 30 m/s, dt = 1 ms, first-order hold, so one
simulation is 8,334 steps of the 4-state quarter car. A batch of N simulations is
``n_seeds × n_designs`` with n_seeds = min(N, 10) and n_designs = N // n_seeds (every design over
every road seed; powers of ten split exactly). The designs are spread over f_ns 1–4 Hz,
ξ 0.1–0.9.

Work is counted as 64 flops per simulation-step (FMA = 2; see ``_common.FLOP_BREAKDOWN``):
advance 4 mul + 16 FMA, outputs 3 mul + 7 FMA, sums 3 FMA, max/abs/compare/count ≈ 5.

Measured, in one run:

* ``qcm_jax.simulate.simulate`` (float32, time domain) for batches 1 … 100k: steady state (min of
  repeats, ``block_until_ready``), compile time (first call − steady state) and the peak RSS
  (VmHWM) of a fresh process that imports qcm_jax and runs that one batch.
* ``scipy.signal.lsim``, one simulation at a time (the paper's method), time per simulation
  extrapolated to the batch; a vectorized numpy loop over time (float32 and float64, FOH by
  ``scipy.linalg.expm``); ``simulate(..., method="spectral")`` on the same designs.
* ``simulate`` with a tyre damper (c_p = 300 N·s/m) beside the same batch without one.
* ``qcm-jax simulate`` of one design from a cold process, with and without a persistent
  compilation cache; the paper's Figs. 6–7 grid (201 × 5 designs × 32 seeds).

Usage::

    python benchmarks/bench_simulate.py             # full run, writes results/simulate.json
    python benchmarks/bench_simulate.py --quick     # tiny sizes (the smoke test)
    python benchmarks/bench_simulate.py --max-batch 10000 --repeats 5
    python benchmarks/bench_simulate.py --overhead --baseline /tmp/base   # simulate vs kernel

``--overhead`` measures only what ``simulate`` adds around the kernel at 100,000 simulations:
fresh processes, each timing ``simulate`` and the kernel alone (best of ``--repeats``, at
least 7), and with ``--baseline DIR`` (a checkout of another commit) the same in that tree's
``qcm_jax`` (``PYTHONPATH=DIR``), the trees taking turns for ``--rounds`` rounds: on a shared
machine only such pairs compare. Writes ``results/simulate_overhead.json``.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as C  # noqa: E402

FULL_BATCHES = (1, 10, 100, 1_000, 10_000, 100_000)
QUICK_BATCHES = (1, 10)
QUICK_LENGTH = 833 * 30.0 * 1e-3  # m: 834 steps, so that --quick runs in seconds
MEMORY_LIMIT_MIB = 2048.0


def _scenario(length: float):
    from qcm_jax.simulate import Scenario

    sc = Scenario()
    return sc._replace(road=sc.road._replace(length=float(length)))


def _roads64(sc, seeds) -> np.ndarray:
    """Road heights ``(n_seeds, T)`` as float64 numpy (synthesized in float32: this process
    keeps x64 off so that the float32 kernel is timed exactly as users run it)."""
    from qcm_jax import road as road_lib

    h = road_lib.road_samples(sc.road, np.asarray(seeds), sc.speed, sc.dt, dtype=np.float32)
    return np.asarray(h, np.float64)


# ---------------------------------------------------------------------------------------------
# qcm_jax
# ---------------------------------------------------------------------------------------------


def run_throughput(sc, batches, repeats: int, peak_gflops: float, max_batch: int | None = None,
                   kernel: str | None = None):
    """Time-domain ``simulate`` for each batch size; one row (dict) per batch.

    ``kernel`` is passed to ``simulate`` (None: ``$QCM_JAX_KERNEL``, i.e. the default).
    """
    from qcm_jax import native
    from qcm_jax.simulate import n_steps, simulate

    steps = n_steps(sc)
    chunk = {} if max_batch is None else {"max_batch": int(max_batch)}
    chunk["kernel"] = kernel
    name = native.resolve(kernel)
    rows = []
    for n in batches:
        n_seeds, n_designs = C.design_split(n)
        k_s, b_s = C.designs(n_designs)
        seeds = np.arange(n_seeds)
        t = C.time_call(lambda: simulate(sc, k_s, b_s, seeds, **chunk), repeats)
        sims = n_seeds * n_designs
        gflops = sims * steps * C.FLOPS_PER_SIM_STEP / t.best_s / 1e9
        rows.append({
            "n_simulations": sims, "n_seeds": n_seeds, "n_designs": n_designs,
            "max_batch": max_batch or "default", "steps": steps, "first_s": t.first_s,
            "best_s": t.best_s,
            "compile_s": t.compile_s, "times_s": t.times_s,
            "simulations_per_s": sims / t.best_s, "steps_per_s": sims * steps / t.best_s,
            "gflops": gflops, "percent_of_peak": 100.0 * gflops / peak_gflops, "kernel": name,
        })
        print(f"  time domain  N = {sims:>7,} ({name:>6}): {t.best_s:8.4f} s, compile "
              f"{t.compile_s:6.2f} s, {sims / t.best_s:10.4g} sim/s, {gflops:6.2f} GFLOP/s",
              flush=True)
    return rows


def run_tyre_damper(sc, n: int, repeats: int, c_p: float = 300.0):
    """The tyre damper's cost: ``simulate`` of the same ``n`` simulations with c_p = 0 (the
    paper's tyre: the kernel skips the damper's terms) and c_p > 0, timed alternately in this
    process; the ratio is the cost of the damped path (one more FMA and a lookahead sample per
    step for F_dyn)."""
    from qcm_jax.simulate import simulate

    n_seeds, n_designs = C.design_split(n)
    k_s, b_s = C.designs(n_designs)
    seeds = np.arange(n_seeds)
    damped = sc._replace(vehicle=sc.vehicle._replace(tyre_damping=float(c_p)))
    best = {"undamped": [], "damped": []}
    for _ in range(max(1, repeats)):
        for name, scen in (("undamped", sc), ("damped", damped)):
            best[name].append(C.time_call(lambda: simulate(scen, k_s, b_s, seeds), 1).best_s)
    row = {"n_simulations": n_seeds * n_designs, "tyre_damping": float(c_p),
           "undamped_best_s": min(best["undamped"]), "damped_best_s": min(best["damped"]),
           "times_s": best}
    row["damped_over_undamped"] = row["damped_best_s"] / row["undamped_best_s"]
    print(f"  tyre damper  N = {row['n_simulations']:>7,}: c_p = 0 {row['undamped_best_s']:.4f} s,"
          f" c_p = {c_p:g} {row['damped_best_s']:.4f} s, ratio "
          f"{row['damped_over_undamped']:.3f}", flush=True)
    return row


def run_kernel_only(sc, batches, repeats: int, peak_gflops: float):
    """The native kernel alone (``qcm_jax.native.recurrence``): roads and coefficients made
    beforehand, all designs in one call. What ``simulate`` adds on top (road synthesis,
    discretization, chunking, transfers) is the difference from the time-domain rows."""
    import jax
    import jax.numpy as jnp

    from qcm_jax import native
    from qcm_jax import road as road_lib
    from qcm_jax.kernel import _c_masks, _lanes_vehicle, _pack, _recurrence
    from qcm_jax.simulate import drive, n_steps

    steps = n_steps(sc)
    rows = []
    for n in batches:
        n_seeds, n_designs = C.design_split(n)
        k_s, b_s = C.designs(n_designs)
        roads = drive(sc, road_lib.road_samples(sc.road, np.arange(n_seeds), sc.speed, sc.dt,
                                                dtype=np.float32))
        lanes = n_seeds * n_designs  # road major, as simulate lays a grid out
        veh = _lanes_vehicle(sc.vehicle, (lanes,), np.float32)
        rec = _recurrence(veh, jnp.asarray(np.tile(k_s, n_seeds), jnp.float32),
                          jnp.asarray(np.tile(b_s, n_seeds), jnp.float32), sc.dt,
                          hold=sc.hold, comfort=sc.comfort, dtype=np.dtype(np.float32))
        pack, mask = _pack(rec, veh.static_force), _c_masks(sc.comfort)[0]
        road_of = jnp.repeat(jnp.arange(n_seeds, dtype=jnp.int32), n_designs)
        sizes = jnp.array([0, roads.shape[1]], jnp.int32)
        call = jax.jit(lambda p, r: native.recurrence(
            p, r, road_of, sizes, n_states=4, n_outputs=3, c_mask=mask,
            damper_mask=_c_masks(sc.comfort)[1]))
        t = C.time_call(lambda: call(pack, roads), repeats)
        sims = n_seeds * n_designs
        gflops = sims * steps * C.FLOPS_PER_SIM_STEP / t.best_s / 1e9
        rows.append({"n_simulations": sims, "best_s": t.best_s, "times_s": t.times_s,
                     "simulations_per_s": sims / t.best_s, "gflops": gflops,
                     "percent_of_peak": 100.0 * gflops / peak_gflops,
                     "threads_per_call": native.threads()})
        print(f"  kernel only  N = {sims:>7,}: {t.best_s:8.4f} s, {sims / t.best_s:10.4g} sim/s, "
              f"{gflops:6.1f} GFLOP/s", flush=True)
    return rows


def run_spectral(sc, batches, repeats: int):
    """``simulate(method="spectral")`` on the same batches (its cost is per design: the
    steady-state RMS does not depend on the seed, so the seed axis is a broadcast)."""
    from qcm_jax.simulate import simulate

    rows = []
    for n in batches:
        n_seeds, n_designs = C.design_split(n)
        k_s, b_s = C.designs(n_designs)
        seeds = np.arange(n_seeds)
        t = C.time_call(lambda: simulate(sc, k_s, b_s, seeds, method="spectral"), repeats)
        rows.append({"n_simulations": n_seeds * n_designs, "n_designs": n_designs,
                     "first_s": t.first_s, "best_s": t.best_s, "compile_s": t.compile_s,
                     "simulations_per_s": n_seeds * n_designs / t.best_s})
        print(f"  spectral     N = {n_seeds * n_designs:>7,}: {t.best_s:8.4f} s", flush=True)
    return rows


_MEMORY_CHILD = """
import numpy as np, jax
import _common as C
from qcm_jax.simulate import Scenario, simulate
sc = Scenario(); sc = sc._replace(road=sc.road._replace(length={length!r}))
import resource
def vm_rss_kib():
    for line in open("/proc/self/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
rss_import = _status_kib("VmHWM")
now_import = vm_rss_kib()
n_seeds, n_designs = C.design_split({n})
k_s, b_s = C.designs(n_designs)
jax.block_until_ready(simulate(sc, k_s, b_s, np.arange(n_seeds), **{chunk!r}))
_report(n_simulations=n_seeds * n_designs, rss_after_import_kib=rss_import,
        vm_rss_after_import_kib=now_import, vm_rss_after_run_kib=vm_rss_kib())
"""


def run_memory(length: float, batches, max_batch: int | None = None):
    """Peak RSS (VmHWM; :func:`_common.run_probe` says why not ``ru_maxrss``) of a fresh
    process that imports qcm_jax, compiles and runs one batch; also its high-water right after
    the imports and its current RSS (VmRSS) before and after the run, so the batch's own share
    shows."""
    chunk = {} if max_batch is None else {"max_batch": int(max_batch)}
    rows = []
    for n in batches:
        out = C.run_probe(_MEMORY_CHILD.format(length=length, n=n, chunk=chunk))
        peak = out["vm_hwm_kib"] / 1024.0
        base = out["rss_after_import_kib"] / 1024.0
        rows.append({"n_simulations": out["n_simulations"], "peak_rss_mib": peak,
                     "rss_after_import_mib": base, "batch_share_mib": peak - base,
                     "vm_rss_after_import_mib": out["vm_rss_after_import_kib"] / 1024.0,
                     "vm_rss_after_run_mib": out["vm_rss_after_run_kib"] / 1024.0,
                     "ru_maxrss_mib": out["ru_maxrss_kib"] / 1024.0,
                     "within_2gb": peak <= MEMORY_LIMIT_MIB, "process_wall_s": out["wall_s"]})
        print(f"  memory       N = {out['n_simulations']:>7,}: peak RSS {peak:7.1f} MiB "
              f"(high-water {base:.1f} after imports; current RSS "
              f"{rows[-1]['vm_rss_after_import_mib']:.1f} after imports, "
              f"{rows[-1]['vm_rss_after_run_mib']:.1f} after the run)", flush=True)
    return rows


# ---------------------------------------------------------------------------------------------
# Baselines
# ---------------------------------------------------------------------------------------------


def _summaries(y: np.ndarray, static_force: float) -> np.ndarray:
    """[acc_rms, fdyn_rms, travel_rms, fdyn_max, liftoff] of outputs ``y (T, 3)``."""
    rms = np.sqrt(np.mean(y * y, axis=0))
    fdyn = y[:, 1]
    return np.array([*rms, np.max(np.abs(fdyn)), np.mean(fdyn < -static_force)])


def run_lsim(sc, n_sims: int):
    """``scipy.signal.lsim`` one simulation at a time, as the paper (MATLAB ``lsim``) does,
    with the RMS/max/lift-off summaries in numpy. Returns per-simulation times and the
    largest relative difference of the RMS values from qcm_jax (float32) on the same runs."""
    import scipy.signal as signal

    from qcm_jax.simulate import n_steps, simulate
    from qcm_jax.vehicle import state_space

    n_seeds, n_designs = C.design_split(n_sims, max_seeds=2)
    k_s, b_s = C.designs(n_designs)
    roads = _roads64(sc, np.arange(n_seeds))
    t = np.arange(roads.shape[1]) * sc.dt
    fstat = sc.vehicle.static_load
    times, ref = [], np.empty((n_seeds, n_designs, 5))
    for s in range(n_seeds):
        for d in range(n_designs):
            t0 = time.perf_counter()
            A, B, Cm, D = state_space(sc.vehicle, k_s[d], b_s[d], xp=np)
            _, y, _ = signal.lsim((A, B, Cm, D), roads[s], t)  # interp=True: FOH
            ref[s, d] = _summaries(y, fstat)
            times.append(time.perf_counter() - t0)
    m = simulate(sc, k_s, b_s, np.arange(n_seeds))
    ours = np.stack([np.asarray(m.acc_rms), np.asarray(m.fdyn_rms), np.asarray(m.travel_rms)], -1)
    rel = float(np.max(np.abs(ours - ref[..., :3]) / np.abs(ref[..., :3])))
    per_sim = float(np.min(times))
    print(f"  scipy lsim   {len(times)} simulations: min {per_sim * 1e3:.1f} ms, "
          f"mean {np.mean(times) * 1e3:.1f} ms per simulation; max rel. diff of RMS vs "
          f"qcm_jax {rel:.2e}", flush=True)
    return {"n_timed": len(times), "steps": n_steps(sc), "per_sim_min_s": per_sim,
            "per_sim_mean_s": float(np.mean(times)), "simulations_per_s": 1.0 / per_sim,
            "max_rel_diff_rms_vs_qcm_jax": rel}


def foh_matrices(A: np.ndarray, B: np.ndarray, dt: float):
    """(A_d, B_0, B_1) of x_{k+1} = A_d x_k + B_0 u_k + B_1 u_{k+1} by one ``scipy.linalg.expm``
    of the block matrix [[A dt, B dt, 0], [0, 0, I], [0, 0, 0]] (what lsim does); batched
    over the leading axis. Single input: B ``(D, n, 1)``."""
    import scipy.linalg as linalg

    n_designs, n = A.shape[0], A.shape[-1]
    block = np.zeros((n_designs, n + 2, n + 2))
    block[:, :n, :n] = A * dt
    block[:, :n, n] = B[:, :, 0] * dt
    block[:, n, n + 1] = 1.0
    e = linalg.expm(block)
    gamma1, gamma2 = e[:, :n, n], e[:, :n, n + 1]
    return e[:, :n, :n], gamma1 - gamma2, gamma2


def numpy_loop(sc, k_s, b_s, roads: np.ndarray, dtype) -> np.ndarray:
    """The whole batch advanced together by a Python loop over time, numpy arithmetic.

    Returns ``(n_seeds, n_designs, 5)``: acc, fdyn, travel RMS, max |F_dyn|, lift-off fraction.
    """
    from qcm_jax.vehicle import state_space

    A, B, Cm, D = state_space(sc.vehicle, k_s, b_s, xp=np)
    ad, b0, b1 = (m.astype(dtype) for m in foh_matrices(A, B, sc.dt))
    ad_t = np.swapaxes(ad, -1, -2)  # (D, 4, 4): row vectors times A_dᵀ
    c_t = np.swapaxes(Cm, -1, -2).astype(dtype)  # (D, 4, 3)
    d = D[:, :, 0].astype(dtype)  # (D, 3)
    u = roads.astype(dtype)  # (S, T)
    n_seeds, n_t = u.shape
    x = np.zeros((n_seeds, len(k_s), 1, 4), dtype)
    sums = np.zeros((n_seeds, len(k_s), 3), dtype)
    fmax = np.zeros((n_seeds, len(k_s)), dtype)
    lift = np.zeros((n_seeds, len(k_s)), dtype)
    fneg = dtype(-sc.vehicle.static_load)
    for k in range(n_t):
        uk = u[:, k, None, None]
        y = (x @ c_t)[:, :, 0, :] + d * uk  # (S, D, 3)
        sums += y * y
        np.maximum(fmax, np.abs(y[..., 1]), out=fmax)
        lift += y[..., 1] < fneg
        if k + 1 < n_t:
            x = x @ ad_t + (b0 * uk + b1 * u[:, k + 1, None, None])[:, :, None, :]
    return np.concatenate([np.sqrt(sums / n_t), fmax[..., None], (lift / n_t)[..., None]], -1)


def run_numpy(sc, n_sims: int, repeats: int, peak_gflops: float):
    """:func:`numpy_loop` in float32 and float64 on a batch of ``n_sims``, with the relative
    difference of its RMS values from qcm_jax's float32 kernel."""
    from qcm_jax.simulate import n_steps, simulate

    n_seeds, n_designs = C.design_split(n_sims)
    k_s, b_s = C.designs(n_designs)
    roads = _roads64(sc, np.arange(n_seeds))
    m = simulate(sc, k_s, b_s, np.arange(n_seeds))
    ours = np.stack([np.asarray(m.acc_rms), np.asarray(m.fdyn_rms), np.asarray(m.travel_rms)], -1)
    steps = n_steps(sc)
    out = {}
    for dtype in (np.float32, np.float64):
        res = {}
        t = C.time_call(lambda: res.setdefault("v", numpy_loop(sc, k_s, b_s, roads, dtype)),
                        max(1, min(repeats, 2)), warm=True)
        rel = float(np.max(np.abs(res["v"][..., :3] - ours) / np.abs(ours)))
        sims = n_seeds * n_designs
        out[np.dtype(dtype).name] = {
            "n_simulations": sims, "best_s": t.best_s, "simulations_per_s": sims / t.best_s,
            "gflops": sims * steps * C.FLOPS_PER_SIM_STEP / t.best_s / 1e9,
            "max_rel_diff_rms_vs_qcm_jax": rel,
        }
        print(f"  numpy loop   N = {sims:>7,} {np.dtype(dtype).name}: {t.best_s:.3f} s, "
              f"{sims / t.best_s:.4g} sim/s; max rel. diff vs qcm_jax {rel:.1e}", flush=True)
    return out


# ---------------------------------------------------------------------------------------------
# Cold start and the paper's sweep
# ---------------------------------------------------------------------------------------------


_CACHE_VARS = ("JAX_COMPILATION_CACHE_DIR", "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS",
               "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES")


def run_cli(runs: int, extra_args=()):
    """Wall time of ``qcm-jax simulate --fn 1.2 --xi 0.3 --quiet`` from a cold process.

    Without a cache: the minimum of ``runs``. With a persistent compilation cache in a fresh
    temporary folder: the first run fills it, the second (reported) reads it. ``runs = 0``
    (the smoke test) skips timing ``import jax`` alone and runs the no-cache case once.
    """
    args = ["simulate", "--fn", "1.2", "--xi", "0.3", "--quiet", *extra_args]
    argv = C.qcm_jax_command() + args
    no_cache = {v: None for v in _CACHE_VARS}
    import_jax = (min(C.time_command([sys.executable, "-c", "import jax, jax.numpy"],
                                     env=no_cache) for _ in range(runs)) if runs else None)
    cold = [C.time_command(argv, env=no_cache) for _ in range(max(1, runs))]
    with tempfile.TemporaryDirectory(prefix="qcm-jax-cache-") as cache:
        env = {"JAX_COMPILATION_CACHE_DIR": cache,
               "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
               "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0"}
        fill = C.time_command(argv, env=env)
        cached = C.time_command(argv, env=env)
        entries = sum(1 for p in Path(cache).rglob("*") if p.is_file())
    print(f"  cold CLI     no cache {min(cold):.2f} s; cache fill {fill:.2f} s, cached "
          f"{cached:.2f} s ({entries} cache files); `import jax` alone "
          f"{import_jax if import_jax is None else round(import_jax, 2)} s", flush=True)
    return {"command": "qcm-jax " + " ".join(args),
            "no_cache_s": min(cold), "no_cache_runs_s": cold, "cache_fill_s": fill,
            "cached_s": cached, "cache_files": entries, "import_jax_s": import_jax,
            "target_s": 2.0}


def run_figs67(sc, n_fn: int, n_xi: int, n_seeds: int, repeats: int, lsim_per_sim_s: float):
    """The paper's Figs. 6–7 grid: f_ns = linspace(0, 10, n_fn) × ξ ∈ linspace(0.1, 0.9, n_xi)
    over ``n_seeds`` seeds, one ``simulate`` call, beside lsim's time extrapolated."""
    from qcm_jax.simulate import simulate
    from qcm_jax.vehicle import stiffness_damping

    f, x = np.meshgrid(np.linspace(0.0, 10.0, n_fn), np.linspace(0.1, 0.9, n_xi), indexing="ij")
    k_s, b_s = stiffness_damping(sc.vehicle.sprung_mass, f.ravel(), x.ravel())
    seeds = np.arange(n_seeds)
    t = C.time_call(lambda: simulate(sc, k_s, b_s, seeds), repeats)
    sims = k_s.size * n_seeds
    lsim_s = sims * lsim_per_sim_s
    print(f"  Figs. 6-7    {n_fn}×{n_xi} designs × {n_seeds} seeds = {sims:,}: cold "
          f"{t.first_s:.2f} s, warm {t.best_s:.2f} s; lsim ≈ {lsim_s:,.0f} s", flush=True)
    return {"n_fn": n_fn, "n_xi": n_xi, "n_seeds": n_seeds, "n_simulations": sims,
            "first_s": t.first_s, "best_s": t.best_s, "compile_s": t.compile_s,
            "lsim_extrapolated_s": lsim_s, "speedup_vs_lsim_warm": lsim_s / t.best_s,
            "speedup_vs_lsim_cold": lsim_s / t.first_s}


# ---------------------------------------------------------------------------------------------
# Report
# ---------------------------------------------------------------------------------------------


_OVERHEAD_PROBE = """
import numpy as np
import bench_simulate as B
sc = B._scenario({length})
sim = B.run_throughput(sc, [{n}], {repeats}, {peak})[0]
ker = B.run_kernel_only(sc, [{n}], {repeats}, {peak})[0]
_report(simulate_s=sim["best_s"], simulate_times_s=sim["times_s"], kernel_s=ker["best_s"],
        kernel_times_s=ker["times_s"], simulate_percent=sim["percent_of_peak"],
        kernel_percent=ker["percent_of_peak"])
"""


def run_overhead(baseline: Path | None, rounds: int, repeats: int, peak: dict, *,
                 quick: bool = False) -> dict:
    """``simulate`` against the kernel alone at 100k simulations (``quick``: 1,000 on a short
    road), in fresh processes, this tree and the baseline's in turn; the best of each tree's
    rounds is reported."""
    trees = {"this": None}
    if baseline is not None:
        trees["baseline"] = Path(baseline).resolve()
    code = _OVERHEAD_PROBE.format(repeats=2 if quick else max(repeats, 7),
                                  peak=peak["peak_gflops"], n=1_000 if quick else 100_000,
                                  length=QUICK_LENGTH if quick else 250.0)
    runs = {name: [] for name in trees}
    for r in range(rounds):
        for name, tree in trees.items():
            env = None if tree is None else {"PYTHONPATH": str(tree), "PYTHONSAFEPATH": "1"}
            got = C.run_probe(code, env=env)
            runs[name].append(got)
            print(f"  round {r + 1} {name:>8}: simulate {got['simulate_s'] * 1e3:6.1f} ms "
                  f"({got['simulate_percent']:.1f} % of peak), kernel alone "
                  f"{got['kernel_s'] * 1e3:6.1f} ms ({got['kernel_percent']:.1f} %), "
                  f"simulate / kernel {got['simulate_s'] / got['kernel_s']:.3f}", flush=True)
    summary = {}
    for name, rows in runs.items():
        sim = min(x["simulate_s"] for x in rows)
        ker = min(x["kernel_s"] for x in rows)
        best = min(rows, key=lambda x: x["simulate_s"])
        summary[name] = {"simulate_best_s": sim, "kernel_best_s": ker,
                         "simulate_over_kernel": sim / ker,
                         "simulate_percent_of_peak": max(x["simulate_percent"] for x in rows),
                         "kernel_percent_of_peak": max(x["kernel_percent"] for x in rows),
                         "best_round": best, "rounds": rows}
        print(f"  {name:>8} best: simulate {sim * 1e3:.1f} ms "
              f"({summary[name]['simulate_percent_of_peak']:.1f} % of peak), kernel "
              f"{ker * 1e3:.1f} ms ({summary[name]['kernel_percent_of_peak']:.1f} %), "
              f"ratio {sim / ker:.3f}", flush=True)
    return {"trees": {k: (str(v) if v else "this checkout") for k, v in trees.items()},
            "summary": summary}


def _ratio(x: float) -> str:
    return f"{x:,.0f}×" if x >= 100 else f"{x:.3g}×"


def tables(res: dict) -> str:
    """The printed (markdown) tables of a result dict."""
    lsim = res["lsim"]
    spec = {r["n_simulations"]: r for r in res["spectral"]}
    mem = {r["n_simulations"]: r for r in res["memory"]}
    rows = []
    for r in res["time_domain"]:
        n = r["n_simulations"]
        s, m = spec.get(n), mem.get(n)
        rows.append([
            f"{n:,} ({r['n_seeds']}×{r['n_designs']:,})", r["best_s"], r["compile_s"],
            C.si(r["simulations_per_s"]), C.si(r["steps_per_s"]), r["gflops"],
            f"{r['percent_of_peak']:.2f} %",
            _ratio(r["simulations_per_s"] / lsim["simulations_per_s"]),
            _ratio(r['best_s'] / s['best_s']) if s else "–",
            m["peak_rss_mib"] if m else None,
        ])
    out = [C.table(["N (seeds×designs)", "steady s", "compile s", "sim/s", "sim-steps/s",
                    "GFLOP/s", "% peak", "vs lsim", "spectral speedup", "peak RSS MiB"], rows)]
    base = [["scipy lsim (1 at a time)", f"{lsim['n_timed']} timed",
             C.si(lsim["simulations_per_s"]),
             "1×", f"{lsim['max_rel_diff_rms_vs_qcm_jax']:.1e}"]]
    for name, r in res["numpy"].items():
        base.append([f"numpy loop {name}", f"N = {r['n_simulations']:,}",
                     C.si(r["simulations_per_s"]),
                     _ratio(r['simulations_per_s'] / lsim['simulations_per_s']),
                     f"{r['max_rel_diff_rms_vs_qcm_jax']:.1e}"])
    td = res["time_domain"][-1]
    base.append([f"qcm_jax float32 (N = {td['n_simulations']:,})", "",
                 C.si(td["simulations_per_s"]),
                 _ratio(td['simulations_per_s'] / lsim['simulations_per_s']), "–"])
    out.append(C.table(["baseline", "batch", "sim/s", "vs lsim", "max rel. diff RMS"], base))
    if res.get("scan_kernel"):
        own = {r["n_simulations"]: r for r in res["time_domain"]}
        alone = {r["n_simulations"]: r for r in res.get("kernel_only", [])}
        rows = []
        for r in res["scan_kernel"]:
            n = r["n_simulations"]
            a = alone.get(n)
            rows.append([
                f"{n:,}", C.si(own[n]["simulations_per_s"]), C.si(r["simulations_per_s"]),
                _ratio(own[n]["simulations_per_s"] / r["simulations_per_s"]),
                f"{own[n]['gflops']:.3g} ({own[n]['percent_of_peak']:.1f} %)",
                f"{r['gflops']:.3g} ({r['percent_of_peak']:.1f} %)",
                f"{a['gflops']:.3g} ({a['percent_of_peak']:.1f} %)" if a else "–"])
        out.append(C.table(
            ["N", f"simulate, {res['scenario']['kernel']} sim/s", "simulate, lax.scan sim/s",
             "ratio", "GFLOP/s (% peak)", "lax.scan GFLOP/s (% peak)",
             "kernel alone GFLOP/s (% peak)"], rows))
    if res.get("tyre_damper"):
        d = res["tyre_damper"]
        out.append(C.table(["tyre damper (simulate)", "c_p = 0 s", "c_p > 0 s", "ratio"], [[
            f"N = {d['n_simulations']:,}, c_p = {d['tyre_damping']:g} N·s/m",
            d["undamped_best_s"], d["damped_best_s"], f"{d['damped_over_undamped']:.3f}"]]))
    cli = res["cli"]
    out.append(C.table(["qcm-jax simulate (1 design), cold process", "wall s"], [
        ["`import jax, jax.numpy` alone", cli["import_jax_s"]],
        ["no compilation cache (min of runs)", cli["no_cache_s"]],
        ["persistent cache, first run (fills it)", cli["cache_fill_s"]],
        ["persistent cache, second run", cli["cached_s"]],
    ]))
    f = res["figs67"]
    out.append(C.table(["Figs. 6–7 workload", "simulations", "cold s", "warm s",
                        "lsim (extrapolated) s", "speedup warm / cold"], [[
        f"{f['n_fn']}×{f['n_xi']} designs × {f['n_seeds']} seeds", f["n_simulations"],
        f["first_s"], f["best_s"], f["lsim_extrapolated_s"],
        f"{_ratio(f['speedup_vs_lsim_warm'])} / {_ratio(f['speedup_vs_lsim_cold'])}"]]))
    return "\n\n".join(out)


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="tiny sizes (smoke test)")
    p.add_argument("--max-batch", type=int, default=None,
                   help="largest batch size to run (caps 1 … 100k)")
    p.add_argument("--chunk", type=int, default=None,
                   help="simulate(max_batch=...) (default: the library's)")
    p.add_argument("--devices", type=int, default=None,
                   help="split the CPU into N XLA devices (qcm_jax.distributed."
                        "use_cpu_devices); default: JAX's default, one CPU device")
    p.add_argument("--kernel", choices=("auto", "native", "scan"), default=None,
                   help="time-domain kernel for every run, child processes included (sets "
                        "QCM_JAX_KERNEL; default: the library's, auto). Unless it is scan, the "
                        "lax.scan kernel is also timed at N >= 10k for comparison")
    p.add_argument("--repeats", type=int, default=3, help="steady-state repeats (min is kept)")
    p.add_argument("--lsim-sims", type=int, default=None, help="lsim runs to time (default 6)")
    p.add_argument("--numpy-batch", type=int, default=None, help="numpy loop batch (1,000)")
    p.add_argument("--overhead", action="store_true",
                   help="only simulate against the kernel alone at 100k (see the docstring)")
    p.add_argument("--baseline", type=Path, default=None, metavar="DIR",
                   help="with --overhead: another checkout measured in turn with this one")
    p.add_argument("--rounds", type=int, default=3, help="with --overhead: rounds per tree")
    p.add_argument("--out", type=Path, default=None,
                   help="JSON to write (default results/simulate.json, with --overhead "
                        "results/simulate_overhead.json)")
    return p.parse_args(argv)


def main(argv=None) -> dict:
    """Run everything, print the tables, write the JSON; returns the result dict."""
    import jax

    args = parse_args(argv)
    if args.kernel:
        os.environ["QCM_JAX_KERNEL"] = args.kernel  # children (memory, CLI) inherit it
    if args.devices:
        from qcm_jax import distributed

        distributed.use_cpu_devices(args.devices)  # before JAX's first computation
    if args.overhead:
        info = C.machine_info()
        peak = C.cpu_peak(info, None if args.quick else C.measure_fma_peak(info))
        print(C.describe_peak(info, peak), flush=True)
        res = {"benchmark": "simulate_overhead", "machine": info, "peak": peak,
               "command": " ".join(["python", "benchmarks/bench_simulate.py",
                                    *(argv if argv is not None else sys.argv[1:])]),
               **run_overhead(args.baseline, args.rounds, args.repeats, peak,
                              quick=args.quick)}
        C.write_json(args.out or C.RESULTS_DIR / "simulate_overhead.json", res)
        return res
    args.out = args.out or C.RESULTS_DIR / "simulate.json"
    quick = args.quick
    length = QUICK_LENGTH if quick else 250.0
    sc = _scenario(length)
    from qcm_jax import native
    from qcm_jax.simulate import n_steps

    batches = list(QUICK_BATCHES if quick else FULL_BATCHES)
    if args.max_batch:
        batches = [n for n in batches if n <= args.max_batch] or [min(batches)]
    info = C.machine_info()
    peak = C.cpu_peak(info, None if quick else C.measure_fma_peak(info))
    print(C.describe_peak(info, peak))
    print(f"Scenario: L = {length:g} m, v = {sc.speed:g} m/s, dt = {sc.dt:g} s, "
          f"{n_steps(sc):,} steps, {sc.hold.upper()}; float32; jax {jax.__version__}; "
          f"{len(jax.devices())} device(s)", flush=True)
    kernel = native.resolve(None)
    print(f"Kernel: {kernel} ({native.available()[1]}; {native.threads()} thread(s) per call)",
          flush=True)
    repeats = 1 if quick else args.repeats
    res = {
        "benchmark": "simulate",
        "command": " ".join(["python", "benchmarks/bench_simulate.py", *(argv or sys.argv[1:])]),
        "quick": quick,
        "machine": info,
        "peak": peak,
        "flops_per_sim_step": C.FLOPS_PER_SIM_STEP,
        "flop_breakdown": C.FLOP_BREAKDOWN,
        "scenario": {"length_m": length, "speed_m_s": sc.speed, "dt_s": sc.dt,
                     "steps": n_steps(sc), "hold": sc.hold, "dtype": "float32",
                     "devices": len(jax.devices()), "max_batch": args.chunk or "default",
                     "kernel": kernel, "native_available": native.available()[1],
                     "native_threads_per_call": native.threads()},
        "split": "n_seeds = min(N, 10), n_designs = N // n_seeds; every design over every seed",
    }
    res["time_domain"] = run_throughput(sc, batches, repeats, peak["peak_gflops"], args.chunk)
    if kernel != "scan":  # the lax.scan kernel beside it, in the same run
        big = [n for n in batches if n >= 10_000] or batches[-1:]
        res["scan_kernel"] = run_throughput(sc, big, repeats, peak["peak_gflops"], args.chunk,
                                            kernel="scan")
        if kernel == "native":
            res["kernel_only"] = run_kernel_only(sc, big, max(repeats, 5), peak["peak_gflops"])
    res["tyre_damper"] = run_tyre_damper(sc, batches[-1], max(repeats, 3))
    res["spectral"] = run_spectral(sc, batches, repeats)
    res["memory"] = run_memory(length, batches if not quick else batches[-1:], args.chunk)
    res["lsim"] = run_lsim(sc, args.lsim_sims or (2 if quick else 6))
    res["numpy"] = run_numpy(sc, args.numpy_batch or (10 if quick else 1000), repeats,
                             peak["peak_gflops"])
    # --quick times the light spectral path: the smoke test checks the plumbing, not 2 s.
    res["cli"] = run_cli(0, ["--method", "spectral"]) if quick else run_cli(2)
    res["figs67"] = (run_figs67(sc, 5, 2, 2, 1, res["lsim"]["per_sim_min_s"]) if quick else
                     run_figs67(sc, 201, 5, 32, repeats, res["lsim"]["per_sim_min_s"]))
    lsim_rate = res["lsim"]["simulations_per_s"]
    res["ratios"] = {
        "vs_lsim": {str(r["n_simulations"]): r["simulations_per_s"] / lsim_rate
                    for r in res["time_domain"]},
        "spectral_vs_time": {str(t["n_simulations"]): t["best_s"] / s["best_s"]
                             for t, s in zip(res["time_domain"], res["spectral"])},
        "targets": {"vs_lsim_at_batch_ge_10k": 2000.0, "spectral_vs_time": 10.0,
                    "cold_cli_s": 2.0, "memory_100k_mib": MEMORY_LIMIT_MIB},
    }
    text = tables(res)
    print()
    print(text)
    C.write_json(args.out, res)
    print(f"\nwrote {args.out}")
    return res


if __name__ == "__main__":
    main()
