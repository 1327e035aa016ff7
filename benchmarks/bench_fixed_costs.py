"""What a user waits for besides the kernel: start-up, compilation, I/O — per command.

Every run is a fresh Python process calling ``qcm_jax.cli.main(argv)`` (what the ``qcm-jax``
console script does), timed from process start to exit, with JAX's own compile events counted
(``jax.monitoring``: ``/jax/core/compile/backend_compile_duration`` is one XLA compilation;
persistent-cache hits are counted apart):

* **cold**: no compilation cache at all (``QCM_JAX_CACHE_DIR=off``, JAX's variables removed);
  the native kernel's build cache is kept (it is built once per machine, ~3 s);
* **warm**: a fresh process with a persistent compilation cache that an earlier run of the
  same command filled (what every run after the first sees); JAX reports a program read from
  the cache as a compilation too, so the programs really compiled are the difference;
* **hot**: the same command a second time *in the same process* (nothing left to compile or
  import): what the simulations, road synthesis and file writing themselves cost.

Commands: ``simulate`` (a small grid), ``sweep`` (100,000 designs × 1 road, no figures),
``optimize`` (the default NSGA-II run) and ``reproduce`` (the paper end to end); and the Monte
Carlo pair: 1 design × 100,000 roads beside 100,000 designs × 1 road, with peak RSS; and
``grad``, the README's Python example of JAX transformations through ``simulate`` (the first
``jax.grad`` of a mass, the next with another mass, ``jax.vmap`` over 5 masses, twice) and
``jax.jit(jax.grad)`` over 4,096 designs on the paper's road (twice; its peak RSS is the
process's), each step's wall time and compilations in one fresh process, cold and warm. The
sweep's throughput is compared with ``scipy.signal.lsim`` timed in the same run on the same
samples (one simulation at a time, as the paper's MATLAB ``lsim``, in a process of its own with
one BLAS thread: see ``_ONE_THREAD``).

With ``--baseline DIR`` (a checkout of another commit, e.g. ``git worktree add /tmp/base
<commit>``) every run is made for both trees in turn, the baseline's processes importing its
``qcm_jax`` (``PYTHONPATH=DIR``, ``PYTHONSAFEPATH=1``): on a shared machine only such pairs,
taken in the same minute, compare.

Usage::

    python benchmarks/bench_fixed_costs.py            # ~10 min; results/fixed_costs.json
    python benchmarks/bench_fixed_costs.py --quick    # small sizes, a smoke test
    python benchmarks/bench_fixed_costs.py --only reproduce --baseline /tmp/base
    python benchmarks/bench_fixed_costs.py --only sweep --warm-repeats 5 --baseline /tmp/base
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path


sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as C  # noqa: E402

_PROBE = """
import time as _time
_t0 = _time.perf_counter()
from jax import monitoring as _mon
_compiles, _hits = [], []
def _listen(name, secs, **kw):
    if name == "/jax/core/compile/backend_compile_duration":
        _compiles.append(secs)
    elif name == "/jax/compilation_cache/cache_retrieval_time_sec":
        _hits.append(secs)
_mon.register_event_duration_secs_listener(_listen)
from qcm_jax.cli import main as _main
_t1 = _time.perf_counter()
_rc = _main({argv!r})
_t2 = _time.perf_counter()
_hot = None
if {hot!r}:
    _n = len(_compiles)
    _t = _time.perf_counter()
    _main({argv!r})
    _hot = _time.perf_counter() - _t
    _hot_compiles = len(_compiles) - _n
    del _compiles[_n:]
_report(rc=_rc, import_s=_t1 - _t0, main_s=_t2 - _t1, hot_s=_hot,
        compiles=len(_compiles), compile_s=sum(_compiles),
        compiles_over_0_1s=sum(c > 0.1 for c in _compiles),
        compile_s_over_0_1s=sum(c for c in _compiles if c > 0.1),
        cache_hits=len(_hits), cache_read_s=sum(_hits))
"""


def commands(quick: bool) -> dict:
    """name → argv (without ``--out``) of each measured command."""
    n_sweep = (10, 100) if quick else (1000, 100)
    n_mc = 2000 if quick else 100_000
    opt = ["--generations", "5", "--pop", "16"] if quick else []
    rep = ["--generations", "5", "--pop", "16", "--seeds", "2"] if quick else []
    return {
        "simulate": ["simulate", "--fn", "1", "1.2", "--xi", "0.2", "--seeds", "8"],
        f"sweep {n_sweep[0] * n_sweep[1]:,} designs": [
            "sweep", "--fn", f"0.5:4:{n_sweep[0]}", "--xi", f"0.1:0.9:{n_sweep[1]}",
            "--seeds", "1", "--no-figures"],
        "optimize": ["optimize", *opt],
        "reproduce": ["reproduce", "--quiet", *rep],
        f"monte carlo: 1 design x {n_mc:,} roads": [
            "simulate", "--fn", "1", "--xi", "0.2", "--seeds", str(n_mc)],
        f"grid: {n_mc:,} designs x 1 road": [
            "simulate", "--fn", f"0.5:4:{n_mc}", "--xi", "0.2", "--seeds", "1"],
    }


def tree_env(tree: Path | None) -> dict:
    """Env overrides that make a child process import ``tree``'s qcm_jax (None: this one)."""
    if tree is None:
        return {}
    return {"PYTHONPATH": str(tree), "PYTHONSAFEPATH": "1"}  # not the cwd's (this checkout)


def run_command(name: str, argv: list, work: Path, *, hot: bool, timeout: float,
                trees: dict, warm_repeats: int = 1) -> dict:
    """Cold, warm and (if ``hot``) hot runs of one command in each of ``trees`` (label →
    checkout or None for this one), interleaved; see the module docstring. The warm run is
    the fastest first run of ``warm_repeats`` fresh processes (each tree's in turn)."""
    out = str(work / "out")
    full = [*argv, "--out", out, "--force"]
    envs = {}
    for label, tree in trees.items():
        cache = work / f"xla-{label}-{abs(hash(name))}"
        envs[label] = ({**C.no_cache_env(), **tree_env(tree), "QCM_JAX_CACHE_DIR": "off"},
                       {**C.no_cache_env(), **tree_env(tree), "QCM_JAX_CACHE_DIR": str(cache)})
    rows = {label: {"command": "qcm-jax " + " ".join(argv)} for label in trees}
    for label in trees:
        rows[label]["cold"] = C.run_probe(_PROBE.format(argv=full, hot=False),
                                          env=envs[label][0], timeout=timeout)
    for label in trees:  # fill the cache
        C.run_probe(_PROBE.format(argv=full, hot=False), env=envs[label][1], timeout=timeout)
    for _ in range(max(1, int(warm_repeats))):
        for label in trees:
            w = C.run_probe(_PROBE.format(argv=full, hot=hot), env=envs[label][1],
                            timeout=timeout)
            # The warm process runs the command twice when ``hot``: its first run is the
            # warm one.
            w["first_run_s"] = w["wall_s"] - (w["hot_s"] or 0.0)
            runs = rows[label].setdefault("warm_first_runs_s", [])
            runs.append(w["first_run_s"])
            if "warm" not in rows[label] or w["first_run_s"] < rows[label]["warm"]["first_run_s"]:
                rows[label]["warm"] = w
    for label, row in rows.items():
        c, w = row["cold"], row["warm"]
        tag = name if label == "this" else f"  ({label})"
        print(f"  {tag:<36} cold {c['wall_s']:6.1f} s ({c['compiles']:3d} compilations, "
              f"{c['compiles_over_0_1s']:2d} > 0.1 s, {c['compile_s']:5.1f} s compiling)   warm "
              f"{w['first_run_s']:6.1f} s ({w['compiles'] - w['cache_hits']} compiled, "
              f"{w['cache_hits']} from cache, {w['compile_s'] - w['cache_read_s']:.1f} s)"
              + (f"   hot {w['hot_s']:6.2f} s" if w.get("hot_s") is not None else "")
              + f"   peak RSS {w['vm_hwm_kib'] / 1024:6.0f} MiB", flush=True)
    row = rows["this"]
    if "baseline" in rows:
        b = rows["baseline"]
        row["baseline"] = b
        row["cold_over_baseline"] = row["cold"]["wall_s"] / b["cold"]["wall_s"]
        row["warm_over_baseline"] = row["warm"]["first_run_s"] / b["warm"]["first_run_s"]
        print(f"  {'':<36} this / baseline: cold {row['cold_over_baseline']:.2f}x, warm "
              f"{row['warm_over_baseline']:.2f}x", flush=True)
    return row


_GRAD_PROBE = """
import time as _time
_t0 = _time.perf_counter()
from jax import monitoring as _mon
_compiles = []
def _listen(name, secs, **kw):
    if name == "/jax/core/compile/backend_compile_duration":
        _compiles.append(secs)
_mon.register_event_duration_secs_listener(_listen)
import jax
import jax.numpy as jnp
import qcm_jax as q
from qcm_jax import compilation_cache
compilation_cache.enable()  # as a script does (QCM_JAX_CACHE_DIR=off: none)
_t1 = _time.perf_counter()
def comfort(m_s):
    sc = q.Scenario(vehicle=q.Vehicle(sprung_mass=m_s), road=q.RoadSpec(length={length!r}))
    return q.simulate(sc, [9870.0], [628.0], seeds=range(8)).acc_rms.mean()
_steps = {{}}
def _timed(label, f):
    n, t = len(_compiles), _time.perf_counter()
    jax.block_until_ready(f())
    _steps[label] = {{"s": _time.perf_counter() - t, "compiles": len(_compiles) - n,
                      "compile_s": sum(_compiles[n:])}}
_timed("grad_first", lambda: jax.grad(comfort)(250.0))
_timed("grad_new_mass", lambda: jax.grad(comfort)(260.0))
_timed("vmap_first", lambda: jax.vmap(comfort)(jnp.linspace(200.0, 400.0, 5)))
_timed("vmap_new_masses", lambda: jax.vmap(comfort)(jnp.linspace(210.0, 410.0, 5)))
_n = {designs!r}
_k, _b = jnp.linspace(8000.0, 20000.0, _n), jnp.full(_n, 628.0)
_grad = jax.jit(jax.grad(lambda k: q.simulate(q.Scenario(), k, _b).acc_rms.sum()))
_timed("grad_designs_first", lambda: _grad(_k))
_timed("grad_designs_again", lambda: _grad(_k + 1.0))
_report(import_s=_t1 - _t0, steps=_steps, grad_designs=_n)
"""


def run_transformations(work: Path, *, quick: bool, timeout: float, trees: dict,
                        warm_repeats: int = 1) -> dict:
    """The ``grad`` case (module docstring): cold (no cache) and warm (a filled cache) fresh
    processes per tree, interleaved; the warm process with the shortest total is kept."""
    code = _GRAD_PROBE.format(length=8.0 if quick else 250.0, designs=64 if quick else 4096)
    rows = {}
    for label, tree in trees.items():
        cache = work / f"xla-grad-{label}"
        cold_env = {**C.no_cache_env(), **tree_env(tree), "QCM_JAX_CACHE_DIR": "off"}
        warm_env = {**C.no_cache_env(), **tree_env(tree), "QCM_JAX_CACHE_DIR": str(cache)}
        rows[label] = {"cold": C.run_probe(code, env=cold_env, timeout=timeout),
                       "_warm_env": warm_env}
        C.run_probe(code, env=warm_env, timeout=timeout)  # fills the cache
    for _ in range(max(1, int(warm_repeats))):
        for label in trees:
            w = C.run_probe(code, env=rows[label]["_warm_env"], timeout=timeout)
            rows[label].setdefault("warm_runs", []).append(w)
            if "warm" not in rows[label] or w["wall_s"] < rows[label]["warm"]["wall_s"]:
                rows[label]["warm"] = w
    for label, row in rows.items():
        del row["_warm_env"]
        for kind in ("cold", "warm"):
            steps = "   ".join(f"{k} {v['s']:.2f} s ({v['compiles']} compiled)"
                               for k, v in row[kind]["steps"].items())
            print(f"  grad ({label}, {kind}): {steps}   peak RSS "
                  f"{row[kind]['vm_hwm_kib'] / 1024:.0f} MiB", flush=True)
    row = rows["this"]
    if "baseline" in rows:
        row["baseline"] = rows["baseline"]
        row["over_baseline"] = {
            kind: {k: v["s"] / rows["baseline"][kind]["steps"][k]["s"]
                   for k, v in row[kind]["steps"].items()} for kind in ("cold", "warm")}
        print("  grad this / baseline: " + "; ".join(
            f"{kind} " + ", ".join(f"{k} {r:.3f}x" for k, r in ratios.items())
            for kind, ratios in row["over_baseline"].items()), flush=True)
    return row


_LSIM_PROBE = """
import time
import jax.numpy as jnp
import numpy as np
from scipy import signal
import qcm_jax as q
from qcm_jax.simulate import plant
sc = q.Scenario()
h = np.asarray(q.road_samples(sc.road, np.arange({n}), sc.speed, sc.dt, dtype=jnp.float64))
t = np.arange(h.shape[1]) * sc.dt
k_s, b_s = q.stiffness_damping(250.0, 1.0, 0.2)
A, B, Cm, D = plant(sc.vehicle, np.array(k_s), np.array(b_s), xp=np)
times = []
for _ in range({rounds}):
    for road in h:
        t0 = time.perf_counter()
        signal.lsim((A, B, Cm, D), road, t)
        times.append(time.perf_counter() - t0)
_report(min_s=min(times), median_s=float(np.median(times)))
"""
# lsim with one BLAS thread: its many tiny products gain nothing from a second thread, and on a
# loaded 2-core machine the threaded run took 47-100 ms a simulation where one thread took
# 25-32 ms (08:50 UTC, load ~3): the baseline would flatter every ratio.
_ONE_THREAD = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def lsim_per_simulation(n: int = 5, rounds: int = 3) -> dict:
    """``scipy.signal.lsim`` (FOH) on the paper's scenario, one simulation at a time (as the
    paper's MATLAB ``lsim``), in a fresh process with one BLAS thread: ``{"min_s",
    "median_s"}`` per simulation over ``rounds`` × ``n`` roads."""
    got = C.run_probe(_LSIM_PROBE.format(n=n, rounds=rounds), env=_ONE_THREAD)
    return {"min_s": got["min_s"], "median_s": got["median_s"]}


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="small sizes (a smoke test)")
    p.add_argument("--only", nargs="*", help="run only the commands whose name starts so")
    p.add_argument("--out", default=str(C.RESULTS_DIR / "fixed_costs.json"))
    p.add_argument("--timeout", type=float, default=900.0, help="per run, s")
    p.add_argument("--warm-repeats", type=int, default=1, metavar="N",
                   help="warm runs per command (fresh processes, trees interleaved); the "
                        "fastest is reported, all are recorded (the VM is shared: noisy)")
    p.add_argument("--baseline", metavar="DIR",
                   help="also time the qcm_jax of this checkout, each run beside this one's")
    return p.parse_args(argv)


def main(argv=None) -> dict:
    args = parse_args(argv)
    info = C.machine_info()
    result = {"benchmark": "fixed_costs", "quick": args.quick, "machine": info,
              "load_average_start": C.load_average(), "commands": {},
              "baseline": args.baseline}
    trees = {"this": None}
    if args.baseline:
        trees["baseline"] = Path(args.baseline).resolve()
    for tree in trees.values():  # each tree's native kernel built (once per source) untimed
        C.run_probe(_PROBE.format(argv=["simulate", "--fn", "1", "--xi", "0.2", "--quiet"],
                                  hot=False), env={**tree_env(tree), "QCM_JAX_CACHE_DIR": "off"},
                    timeout=args.timeout)
    with tempfile.TemporaryDirectory(prefix="qcm-fixed-") as tmp:
        for name, argv_ in commands(args.quick).items():
            if args.only and not any(name.startswith(o) for o in args.only):
                continue
            work = Path(tmp) / str(len(result["commands"]))
            work.mkdir()
            hot = not name.startswith(("optimize", "reproduce"))
            result["commands"][name] = run_command(name, argv_, work, hot=hot,
                                                   timeout=args.timeout, trees=trees,
                                                   warm_repeats=args.warm_repeats)
        if not args.only or any("grad".startswith(o) for o in args.only):
            work = Path(tmp) / "grad"
            work.mkdir()
            result["commands"]["grad"] = run_transformations(
                work, quick=args.quick, timeout=args.timeout, trees=trees,
                warm_repeats=args.warm_repeats)
    timed = lsim_per_simulation(3 if args.quick else 5, 1 if args.quick else 3)
    lsim = timed["min_s"]
    result["lsim_s_per_simulation"] = lsim
    result["lsim_median_s_per_simulation"] = timed["median_s"]
    cmds = result["commands"]
    for name, row in cmds.items():
        if name.startswith("sweep"):
            sims = int(name.split()[1].replace(",", ""))
            row["x_lsim_warm"] = lsim * sims / row["warm"]["first_run_s"]
            row["x_lsim_hot"] = lsim * sims / row["warm"]["hot_s"]
            print(f"  {name}: {row['x_lsim_warm']:,.0f}x lsim per simulation from a fresh "
                  f"process with warm caches, {row['x_lsim_hot']:,.0f}x hot "
                  f"(lsim {lsim * 1e3:.1f} ms per simulation, this run)")
    mc = [r for n, r in cmds.items() if n.startswith("monte carlo")]
    grid = [r for n, r in cmds.items() if n.startswith("grid")]
    if mc and grid:
        ratio = mc[0]["warm"]["first_run_s"] / grid[0]["warm"]["first_run_s"]
        result["monte_carlo_over_grid_warm"] = ratio
        if mc[0]["warm"].get("hot_s") and grid[0]["warm"].get("hot_s"):
            result["monte_carlo_over_grid_hot"] = mc[0]["warm"]["hot_s"] / grid[0]["warm"]["hot_s"]
        print(f"  monte carlo / grid: {ratio:.2f}x wall (warm), peak RSS "
              f"{mc[0]['warm']['vm_hwm_kib'] / 1024:.0f} vs "
              f"{grid[0]['warm']['vm_hwm_kib'] / 1024:.0f} MiB")
    result["load_average_end"] = C.load_average()
    C.write_json(args.out, result)
    return result


if __name__ == "__main__":
    main()
