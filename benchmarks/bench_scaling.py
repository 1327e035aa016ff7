"""How the time-domain simulator's cost scales: with steps, with batch size, with devices.

* Steps, 10³ … 10⁶: the road length is set so that T = L/(v·dt) + 1 samples (v = 30 m/s,
  dt = 1 ms, so L = 30 m … 30 km). The harmonic cut-off n_max stays 4 cycles/m, so the road's
  harmonic count 4·L grows with L; that only changes the road synthesis (one irfft per seed),
  not the kernel. One batch size (``--steps-batch``, default 1,000 = 10 seeds × 100 designs)
  for every length, so the slope measures steps alone.
* Batch, 1 … 100k simulations of the paper's 8,334 steps (n_seeds = min(N, 10), n_designs =
  N // n_seeds), through the public ``simulate``.
* Devices, 1 and 2 CPU devices: a fresh process per count that splits the host with the
  documented ``qcm_jax.distributed.use_cpu_devices(N)`` and runs the public ``simulate``
  (which shards the design axis over a 1-D mesh). Note: with 2 forced host devices on this
  2-core machine, jaxlib 0.10.2 deadlocked (every thread idle, never finishing) on one jitted
  call of ≥ 20,000 simulations (16,000 ran); ``simulate``'s default chunk (4,096 per device)
  stays below that. A hung child is killed after 300 s and reported as an error row.

Each time is the minimum of ``--repeats`` steady-state calls after a first (compiling) call.
Log–log slopes of time against steps and against batch (N ≥ 1,000) are fitted and reported
(1 = linear). Writes results/scaling.json, results/scaling.png (time vs batch) and
results/scaling_steps.png (time vs steps).

Usage::

    python benchmarks/bench_scaling.py            # full run
    python benchmarks/bench_scaling.py --quick    # tiny sizes (the smoke test)
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as C  # noqa: E402

FULL_STEPS = (1_000, 3_000, 10_000, 30_000, 100_000, 300_000, 1_000_000)
QUICK_STEPS = (834, 1_667)
FULL_BATCHES = (1, 3, 10, 30, 100, 300, 1_000, 3_000, 10_000, 30_000, 100_000)
QUICK_BATCHES = (1, 10)
FULL_DEVICE_BATCHES = (1_000, 10_000, 100_000)
QUICK_DEVICE_BATCHES = (10,)
QUICK_LENGTH = 833 * 30.0 * 1e-3  # m: 834 steps (the road of QUICK_STEPS[0])


def _scenario_for_steps(steps: int):
    """The paper's scenario with the road length that gives ``steps`` samples."""
    from qcm_jax.simulate import Scenario, n_steps

    sc = Scenario()
    length = (int(steps) - 1) * sc.speed * sc.dt
    sc = sc._replace(road=sc.road._replace(length=length))
    assert n_steps(sc) == int(steps), (n_steps(sc), steps)
    return sc


def _simulate_time(sc, n: int, repeats: int) -> dict:
    from qcm_jax.simulate import n_steps, simulate

    n_seeds, n_designs = C.design_split(n)
    k_s, b_s = C.designs(n_designs)
    seeds = np.arange(n_seeds)
    t = C.time_call(lambda: simulate(sc, k_s, b_s, seeds), repeats)
    sims, steps = n_seeds * n_designs, n_steps(sc)
    return {"n_simulations": sims, "n_seeds": n_seeds, "n_designs": n_designs, "steps": steps,
            "first_s": t.first_s, "best_s": t.best_s, "compile_s": t.compile_s,
            "sim_steps_per_s": sims * steps / t.best_s,
            "gflops": sims * steps * C.FLOPS_PER_SIM_STEP / t.best_s / 1e9}


def run_steps(steps_list, batch: int, repeats: int) -> list:
    """Cost against the number of steps, one batch size throughout."""
    rows = []
    for steps in steps_list:
        r = _simulate_time(_scenario_for_steps(steps), batch, repeats)
        r["road_length_m"] = (steps - 1) * 30.0 * 1e-3
        rows.append(r)
        print(f"  steps {steps:>9,} (L = {r['road_length_m']:,.0f} m), N = {batch:,}: "
              f"{r['best_s']:.4f} s, {C.si(r['sim_steps_per_s'])} sim-steps/s", flush=True)
    return rows


def run_batch(sc, batches, repeats: int) -> list:
    """Cost against the batch size at a fixed number of steps."""
    rows = []
    for n in batches:
        r = _simulate_time(sc, n, repeats)
        rows.append(r)
        print(f"  batch {r['n_simulations']:>9,}: {r['best_s']:.4f} s, "
              f"{C.si(r['sim_steps_per_s'])} sim-steps/s, {r['gflops']:.2f} GFLOP/s", flush=True)
    return rows


_DEVICE_CHILD = """
from qcm_jax import distributed
distributed.use_cpu_devices({count!r})  # before JAX's first computation
import numpy as np, jax
import _common as C
from qcm_jax.simulate import Scenario, n_steps, simulate
sc = Scenario(); sc = sc._replace(road=sc.road._replace(length={length!r}))
rows = []
for n in {batches!r}:
    n_seeds, n_designs = C.design_split(n)
    k_s, b_s = C.designs(n_designs)
    seeds = np.arange(n_seeds)
    t = C.time_call(lambda: simulate(sc, k_s, b_s, seeds, **{chunk!r}), {repeats!r})
    rows.append(dict(n_simulations=n_seeds * n_designs, n_seeds=n_seeds, n_designs=n_designs,
                     steps=n_steps(sc), first_s=t.first_s, best_s=t.best_s,
                     compile_s=t.compile_s))
_report(devices=len(jax.devices()), rows=rows)
"""


def run_devices(length: float, batches, counts, repeats: int, chunk: int | None = None,
                timeout: float = 300.0) -> list:
    """Time per batch of ``simulate`` on 1 and 2 CPU devices (a fresh process each, split by
    the documented ``qcm_jax.distributed.use_cpu_devices``); a failed or hung child is
    reported as an error row, not raised."""
    from qcm_jax.simulate import n_steps
    from qcm_jax.simulate import Scenario

    sc = Scenario()
    steps = n_steps(sc._replace(road=sc.road._replace(length=length)))
    rows = []
    for count in counts:
        code = _DEVICE_CHILD.format(count=int(count), length=length, batches=tuple(batches),
                                    chunk={} if chunk is None else {"max_batch": int(chunk)},
                                    repeats=int(repeats))
        try:
            out = C.run_probe(code, env={"QCM_JAX_DEVICES": None}, timeout=timeout)
        except (RuntimeError, subprocess.TimeoutExpired) as exc:
            print(f"  devices {count}: FAILED ({type(exc).__name__}: {str(exc)[:200]})")
            rows.append({"devices": count, "error": f"{type(exc).__name__}: {str(exc)[:500]}"})
            continue
        for r in out["rows"]:
            r["devices"] = out["devices"]
            r["sim_steps_per_s"] = r["n_simulations"] * steps / r["best_s"]
            rows.append(r)
            print(f"  devices {out['devices']}, N = {r['n_simulations']:>7,}: {r['best_s']:.4f} s",
                  flush=True)
    ok = [r for r in rows if "error" not in r]
    for r in ok:
        base = [b for b in ok if b["devices"] == 1 and b["n_simulations"] == r["n_simulations"]]
        r["speedup_vs_1_device"] = base[0]["best_s"] / r["best_s"] if base else None
    return rows


def plot(res: dict, out_dir: Path) -> list:
    """scaling.png (time vs batch) and scaling_steps.png (time vs steps)."""
    from qcm_jax.files import save_figure
    from qcm_jax.plots import plot_scaling

    m = res["machine"]
    where = f"{m['cores']} CPU cores, float32"  # the CPU model is in scaling.json
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    b = res["batch"]
    fig = plot_scaling(
        [r["n_simulations"] for r in b],
        [("simulate(), 1 CPU device", [r["best_s"] for r in b])],
        xlabel="batch size (simulations)", ylabel="wall time per call (s)",
        title=f"{b[0]['steps']:,} steps (250 m at 30 m/s, dt = 1 ms, FOH); {where}")
    paths.append(save_figure(fig, out_dir / "scaling.png"))
    s = res["steps"]
    fig = plot_scaling(
        [r["steps"] for r in s],
        [(f"simulate(), batch {s[0]['n_simulations']:,}", [r["best_s"] for r in s])],
        xlabel="time steps per simulation", ylabel="wall time per call (s)",
        title=f"road 30 m … {s[-1]['road_length_m'] / 1e3:g} km at 30 m/s, dt = 1 ms; {where}")
    paths.append(save_figure(fig, out_dir / "scaling_steps.png"))
    import matplotlib.pyplot as plt

    plt.close("all")
    return [str(p) for p in paths]


def tables(res: dict) -> str:
    out = [C.table(["steps", "road m", "batch", "steady s", "compile s", "sim-steps/s",
                    "GFLOP/s"],
                   [[r["steps"], r["road_length_m"], r["n_simulations"], r["best_s"],
                     r["compile_s"], C.si(r["sim_steps_per_s"]), r["gflops"]]
                    for r in res["steps"]])]
    out.append(C.table(["batch (seeds×designs)", "steps", "steady s", "compile s",
                        "sim-steps/s", "GFLOP/s"],
                       [[f"{r['n_simulations']:,} ({r['n_seeds']}×{r['n_designs']:,})",
                         r["steps"], r["best_s"], r["compile_s"],
                         C.si(r["sim_steps_per_s"]), r["gflops"]] for r in res["batch"]]))
    rows = []
    for r in res["devices"]:
        if "error" in r:
            rows.append([r["devices"], "–", "–", "–", r["error"][:60]])
        else:
            sp = r.get("speedup_vs_1_device")
            rows.append([r["devices"], r["n_simulations"], r["best_s"],
                         C.si(r["sim_steps_per_s"]), f"{sp:.2f}×" if sp else "–"])
    out.append(C.table(["devices", "batch", "steady s", "sim-steps/s", "speedup"], rows))
    sl = res["slopes"]
    out.append(C.table(["log–log fit", "slope"], [
        ["time vs steps (all)", f"{sl['steps']:.3f}"],
        ["time vs steps, T ≥ 10,000", f"{sl['steps_ge_10k']:.3f}"],
        ["time vs batch, N ≥ 1,000", f"{sl['batch_ge_1k']:.3f}"],
        ["time vs batch, N ≥ 10,000", f"{sl['batch_ge_10k']:.3f}" if sl.get("batch_ge_10k")
         else "–"],
        ["time vs batch, all N", f"{sl['batch_all']:.3f}"],
    ]))
    return "\n\n".join(out)


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="tiny sizes (smoke test)")
    p.add_argument("--repeats", type=int, default=5, help="steady-state repeats (min is kept)")
    p.add_argument("--max-steps", type=int, default=None, help="cap the steps scan")
    p.add_argument("--max-batch", type=int, default=None, help="cap the batch scans")
    p.add_argument("--steps-batch", type=int, default=None, help="batch of the steps scan (1,000)")
    p.add_argument("--device-chunk", type=int, default=None,
                   help="simulate(max_batch=...) in the device scan (default: the library's)")
    p.add_argument("--out-dir", type=Path, default=C.RESULTS_DIR)
    p.add_argument("--no-plot", action="store_true", help="skip the figures")
    return p.parse_args(argv)


def main(argv=None) -> dict:
    """Run the three scans, print the tables, write scaling.json and the figures."""
    import jax

    from qcm_jax.simulate import Scenario

    args = parse_args(argv)
    quick = args.quick
    repeats = 1 if quick else args.repeats
    steps_list = list(QUICK_STEPS if quick else FULL_STEPS)
    batches = list(QUICK_BATCHES if quick else FULL_BATCHES)
    dev_batches = list(QUICK_DEVICE_BATCHES if quick else FULL_DEVICE_BATCHES)
    if args.max_steps:
        steps_list = [s for s in steps_list if s <= args.max_steps] or steps_list[:1]
    if args.max_batch:
        batches = [n for n in batches if n <= args.max_batch] or batches[:1]
        dev_batches = [n for n in dev_batches if n <= args.max_batch] or dev_batches[:1]
    length = QUICK_LENGTH if quick else Scenario().road.length
    sc = Scenario()
    sc = sc._replace(road=sc.road._replace(length=length))
    info = C.machine_info()
    peak = C.cpu_peak(info, None if quick else C.measure_fma_peak(info))
    print(C.describe_peak(info, peak))
    print(f"jax {jax.__version__}; float32; FOH", flush=True)
    res = {
        "benchmark": "scaling",
        "command": " ".join(["python", "benchmarks/bench_scaling.py", *(argv or sys.argv[1:])]),
        "quick": quick, "machine": info, "peak": peak,
        "flops_per_sim_step": C.FLOPS_PER_SIM_STEP,
        "split": "n_seeds = min(N, 10), n_designs = N // n_seeds; every design over every seed",
    }
    steps_batch = args.steps_batch or (10 if quick else 1000)
    res["steps"] = run_steps(steps_list, steps_batch, repeats)
    res["batch"] = run_batch(sc, batches, repeats)
    res["devices"] = run_devices(length, dev_batches, (1, 2), repeats, args.device_chunk)
    big = [r for r in res["batch"] if r["n_simulations"] >= 1000]
    long = [r for r in res["steps"] if r["steps"] >= 10_000]
    res["slopes"] = {
        "steps": C.loglog_slope([r["steps"] for r in res["steps"]],
                                [r["best_s"] for r in res["steps"]]),
        "steps_ge_10k": C.loglog_slope([r["steps"] for r in long], [r["best_s"] for r in long]),
        "batch_ge_1k": C.loglog_slope([r["n_simulations"] for r in big],
                                      [r["best_s"] for r in big]),
        "batch_all": C.loglog_slope([r["n_simulations"] for r in res["batch"]],
                                    [r["best_s"] for r in res["batch"]]),
    }
    huge = [r for r in res["batch"] if r["n_simulations"] >= 10_000]
    if len(huge) >= 2:
        res["slopes"]["batch_ge_10k"] = C.loglog_slope([r["n_simulations"] for r in huge],
                                                       [r["best_s"] for r in huge])
    res["figures"] = [] if args.no_plot else plot(res, args.out_dir)
    print()
    print(tables(res))
    path = C.write_json(args.out_dir / "scaling.json", res)
    print(f"\nwrote {path}" + "".join(f", {p}" for p in res["figures"]))
    return res


if __name__ == "__main__":
    main()
