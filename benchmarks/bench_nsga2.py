"""NSGA-II: qcm_jax.nsga2 against pymoo on ZDT1-3 (hypervolume and time per generation).

    python benchmarks/bench_nsga2.py --quick     # ~1 minute
    python benchmarks/bench_nsga2.py             # full mode, ~10 minutes on 2 cores

Writes benchmarks/results/nsga2.json and prints the tables. Hypervolume is the exact 2-D area
at the reference point (1.1, 1.1) of each run's final first front (ours: `Result.f`; pymoo:
`res.F`), computed by the same function for both (cross-checked against pymoo's HV indicator).
Times: wall-clock per generation of a whole `minimize` call (initial population included),
minimum over seeds; our compile time is the first call minus a warm call, reported apart.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from qcm_jax import nsga2
from qcm_jax.nsga2 import _problems as problems

REF = np.array([1.1, 1.1])
OURS = {"zdt1": problems.zdt1, "zdt2": problems.zdt2, "zdt3": problems.zdt3}
LOWER, UPPER = problems.zdt_bounds(30)

QUICK = dict(
    seeds=5, hv_pop=100, hv_gens=200, mutation_seeds=5,
    sizes=[(100, 200, 200, 5), (1000, 50, 10, 1), (10_000, 10, 2, 1)],
)
# sizes: (pop, our generations, pymoo generations, pymoo seeds)
FULL = dict(
    seeds=10, hv_pop=100, hv_gens=200, mutation_seeds=10,
    sizes=[(100, 200, 200, 10), (1000, 200, 200, 2), (10_000, 50, 3, 1)],
)


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip() + f" ({os.cpu_count()} cores)"
    except OSError:
        pass
    return platform.processor()


def hypervolume(f: np.ndarray) -> float:
    f32 = jnp.asarray(f, jnp.float32)
    return float(nsga2.hypervolume_2d(f32, jnp.asarray(REF, jnp.float32)))


def run_ours(name, pop, gens, seed, mutation=nsga2.DEFAULT_MUTATION):
    start = time.perf_counter()
    result = nsga2.minimize(OURS[name], LOWER, UPPER, pop_size=pop, n_generations=gens,
                            seed=seed, ref_point=REF, mutation=mutation)
    jax.block_until_ready(result.state)
    return time.perf_counter() - start, hypervolume(np.asarray(result.f, np.float64)), result


def run_pymoo(name, pop, gens, seed):
    from pymoo.algorithms.moo.nsga2 import NSGA2
    from pymoo.optimize import minimize
    from pymoo.problems import get_problem

    start = time.perf_counter()
    res = minimize(get_problem(name), NSGA2(pop_size=pop), ("n_gen", gens), seed=seed,
                   verbose=False)
    return time.perf_counter() - start, hypervolume(np.asarray(res.F, np.float64)), res


def summary(values):
    values = np.asarray(values, float)
    return {"mean": float(values.mean()), "sd": float(values.std(ddof=1)) if len(values) > 1
            else 0.0, "n": len(values), "values": values.tolist()}


def run_sizes(config):
    """Hypervolume and time per generation of both, at each population size."""
    rows = []
    for pop, gens, pymoo_gens, pymoo_seeds in config["sizes"]:
        n_seeds = config["seeds"] if pop <= 1000 else 2
        for name in OURS:
            first, _, _ = run_ours(name, pop, gens, 0)  # compiles
            times, hvs = [], []
            for seed in range(n_seeds):
                elapsed, hv, _ = run_ours(name, pop, gens, seed)
                times.append(elapsed / gens)
                hvs.append(hv)
            compile_s = first - min(times) * gens
            p_times, p_hvs = [], []
            for seed in range(pymoo_seeds):
                elapsed, hv, _ = run_pymoo(name, pop, pymoo_gens, seed)
                p_times.append(elapsed / pymoo_gens)
                p_hvs.append(hv)
            row = dict(
                problem=name, pop=pop, gens=gens, pymoo_gens=pymoo_gens,
                ours_hv=summary(hvs), pymoo_hv=summary(p_hvs),
                ours_s_per_gen=min(times), pymoo_s_per_gen=min(p_times),
                ours_compile_s=compile_s, speedup=min(p_times) / min(times),
            )
            rows.append(row)
            print(
                f"{name} pop={pop:>6} ours {gens} gens: HV {row['ours_hv']['mean']:.4f}"
                f"±{row['ours_hv']['sd']:.4f}, {min(times) * 1e3:8.2f} ms/gen "
                f"(compile {compile_s:.1f} s) | pymoo {pymoo_gens} gens: HV "
                f"{row['pymoo_hv']['mean']:.4f}±{row['pymoo_hv']['sd']:.4f}, "
                f"{min(p_times) * 1e3:8.2f} ms/gen | speed-up {row['speedup']:.1f}x",
                flush=True,
            )
    return rows


def run_mutations(config):
    """Hypervolume of each mutation operator at pop 100 (200 generations), many seeds."""
    out = {}
    for name in OURS:
        for mutation in nsga2.MUTATIONS:
            hvs = [run_ours(name, config["hv_pop"], config["hv_gens"], s, mutation)[1]
                   for s in range(config["mutation_seeds"])]
            out[f"{name}/{mutation}"] = summary(hvs)
            print(f"{name} {mutation:24s} HV {np.mean(hvs):.4f} ± {np.std(hvs, ddof=1):.4f}",
                  flush=True)
    return out


def run_driver_overhead():
    """Per-generation cost of each way of driving a run, and whether their numbers agree.

    `minimize` without a callback (16 generations per compiled call), with a no-op callback
    (the same calls, plus a host copy of each chunk's states and a Python call per
    generation), and a Python loop of `nsga2.step` (one compiled call per generation).
    """
    out = {}
    gens = 48
    for pop in (100, 1000):
        kw = dict(pop_size=pop, n_generations=gens, seed=1, ref_point=REF)
        options = nsga2.Options()

        def plain():
            return nsga2.minimize(problems.zdt1, LOWER, UPPER, **kw).state

        def watched():
            return nsga2.minimize(problems.zdt1, LOWER, UPPER, callback=lambda g, s: None,
                                  **kw).state

        def stepped():
            state = nsga2.init(jax.random.key(1), problems.zdt1, LOWER, UPPER, pop_size=pop,
                               ref_point=REF, options=options)
            for _ in range(gens):
                state = nsga2.step(state, problems.zdt1, options=options)
            return state

        times, finals = {}, {}
        for name, run in (("no_callback", plain), ("callback", watched), ("step_loop", stepped)):
            jax.block_until_ready(run())
            best = np.inf
            for _ in range(5):
                start = time.perf_counter()
                finals[name] = jax.block_until_ready(run())
                best = min(best, time.perf_counter() - start)
            times[name] = best / gens
        same = all(
            all(np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True)
                for a, b in zip(finals["no_callback"], finals[other]))
            for other in ("callback", "step_loop")
        )
        out[str(pop)] = dict(s_per_gen=times, bit_identical=bool(same))
        print(f"pop {pop}: " + ", ".join(f"{k} {v * 1e6:.0f} us/gen" for k, v in times.items())
              + f"; bit-identical {same}", flush=True)
    return out


def check_hv_against_pymoo():
    """Our exact 2-D hypervolume equals pymoo's HV indicator on a real front."""
    from pymoo.indicators.hv import HV

    _, hv, result = run_ours("zdt3", 100, 50, 0)
    return {"ours": hv, "pymoo": float(HV(ref_point=REF)(np.asarray(result.f, np.float64)))}


def print_tables(results):
    print("\n| problem | pop | gens (ours / pymoo) | HV ours | HV pymoo | ms/gen ours | "
          "ms/gen pymoo | speed-up | compile ours (s) |")
    print("|---|---:|---|---|---|---:|---:|---:|---:|")
    for r in results["sizes"]:
        print(f"| {r['problem']} | {r['pop']} | {r['gens']} / {r['pymoo_gens']} | "
              f"{r['ours_hv']['mean']:.4f} ± {r['ours_hv']['sd']:.4f} (n={r['ours_hv']['n']}) | "
              f"{r['pymoo_hv']['mean']:.4f} ± {r['pymoo_hv']['sd']:.4f} "
              f"(n={r['pymoo_hv']['n']}) | {r['ours_s_per_gen'] * 1e3:.2f} | "
              f"{r['pymoo_s_per_gen'] * 1e3:.1f} | {r['speedup']:.0f}x | "
              f"{r['ours_compile_s']:.1f} |")
    print("\n| problem | " + " | ".join(nsga2.MUTATIONS) + " |")
    print("|---|" + "---|" * len(nsga2.MUTATIONS))
    for name in OURS:
        cells = [results["mutations"][f"{name}/{m}"] for m in nsga2.MUTATIONS]
        print(f"| {name} | " + " | ".join(f"{c['mean']:.4f} ± {c['sd']:.4f}" for c in cells)
              + " |")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--quick", action="store_true", help="fewer seeds and generations")
    mode.add_argument("--full", action="store_true", help="the default")
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "nsga2.json"))
    args = parser.parse_args(argv)
    config = QUICK if args.quick else FULL
    import pymoo

    results = dict(
        mode="quick" if args.quick else "full", cpu=cpu_name(), jax=jax.__version__,
        pymoo=pymoo.__version__, dtype="float32", ref_point=REF.tolist(),
        default_mutation=nsga2.DEFAULT_MUTATION, config=config,
    )
    start = time.perf_counter()
    results["sizes"] = run_sizes(config)  # first, so that compile times are real
    results["driver_overhead"] = run_driver_overhead()
    results["mutations"] = run_mutations(config)
    results["hv_check"] = check_hv_against_pymoo()
    results["wall_s"] = time.perf_counter() - start
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=2))
    print_tables(results)
    print(f"\nHV check (ours vs pymoo's HV on one front): {results['hv_check']}")
    print(f"wall time {results['wall_s']:.0f} s; wrote {out}")


if __name__ == "__main__":
    main()
