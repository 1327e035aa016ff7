"""Shared helpers of the benchmark scripts: timing, machine facts, peak FLOP/s, memory, output.

Timing follows the usual JAX discipline: every timed call ends in ``jax.block_until_ready``,
the steady-state time is the minimum over repeats (the least disturbed run), and the first
call's excess over it is reported separately as the compile (plus tracing) time.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Callable, NamedTuple

import numpy as np

BENCH_DIR = Path(__file__).resolve().parent
REPO_DIR = BENCH_DIR.parent
RESULTS_DIR = BENCH_DIR / "results"

# Flops of one simulation-step of the time-domain kernel, an FMA counted as 2 flops:
#   advance  x_{k+1} = A_d x_k + g u_k   (4 states, dense 4×4): 4 mul + 16 FMA  = 36
#   outputs  acc = c·x + d u (4 FMA), fdyn = c0 x0 + d u, travel = x2 − x0 + d u:
#            3 mul + 7 FMA                                                = 17
#   sums     Σacc², Σfdyn², Σtravel²: 3 FMA                               =  6
#   max |fdyn|, lift-off compare and count                                ≈  5
FLOP_BREAKDOWN = {"advance": 36, "outputs": 17, "sums": 6, "max_abs_compare_count": 5}
FLOPS_PER_SIM_STEP = sum(FLOP_BREAKDOWN.values())  # 64


class Timing(NamedTuple):
    """Wall times of one benchmarked call, in s.

    Attributes:
        first_s: the first call (tracing + compilation + one run).
        best_s: the minimum over ``repeats`` later calls (steady state).
        compile_s: ``first_s − best_s`` (≥ 0).
        times_s: every steady-state time.
    """

    first_s: float
    best_s: float
    compile_s: float
    times_s: list


def block(x: Any) -> Any:
    """``jax.block_until_ready`` on a pytree (a no-op for numpy results)."""
    import jax

    return jax.block_until_ready(x)


def time_call(fn: Callable[[], Any], repeats: int = 3, *, warm: bool = False) -> Timing:
    """Time ``fn()`` (blocked until its results are ready) once cold, then ``repeats`` times.

    Args:
        fn: the call, taking no arguments.
        repeats: steady-state runs (≥ 1); the minimum is reported.
        warm: ``fn`` was already compiled elsewhere; the first call is then a plain repeat.
    """
    repeats = max(1, int(repeats))
    t0 = time.perf_counter()
    block(fn())
    first = time.perf_counter() - t0
    times = [] if not warm else [first]
    for _ in range(repeats - (1 if warm else 0)):
        t0 = time.perf_counter()
        block(fn())
        times.append(time.perf_counter() - t0)
    best = min(times) if times else first
    return Timing(first, best, max(first - best, 0.0), times)


def design_split(n_simulations: int, max_seeds: int = 10) -> tuple[int, int]:
    """(n_seeds, n_designs) for a batch of ``n_simulations``: every design over every seed.

    Seeds = min(N, ``max_seeds``) and designs = N // seeds, so powers of ten split exactly
    (100k = 10 seeds × 10,000 designs) and the batch is N, not an approximation of it.
    """
    n = int(n_simulations)
    if n < 1:
        raise ValueError(f"n_simulations = {n}: must be ≥ 1")
    seeds = min(n, int(max_seeds))
    return seeds, max(1, n // seeds)


def designs(n_designs: int, sprung_mass: float = 250.0) -> tuple[np.ndarray, np.ndarray]:
    """``n_designs`` spread over the paper's box (f_ns 1–4 Hz, ξ 0.1–0.9), (k_s, b_s) float64.

    A low-discrepancy (golden-ratio) sequence, so any batch covers the box evenly; the cost of
    a simulation does not depend on the design, but soft and hard springs are both exercised.
    """
    from qcm_jax.vehicle import stiffness_damping

    i = np.arange(int(n_designs), dtype=np.float64)
    fn = 1.0 + 3.0 * ((0.5 + i * 0.6180339887498949) % 1.0)
    xi = 0.1 + 0.8 * ((0.5 + i * 0.4142135623730951) % 1.0)
    return stiffness_damping(sprung_mass, fn, xi)


def loglog_slope(x, y) -> float:
    """Least-squares slope of log y against log x (1.0 = linear scaling)."""
    x = np.asarray(x, np.float64)
    y = np.asarray(y, np.float64)
    ok = np.isfinite(x) & np.isfinite(y) & (x > 0) & (y > 0)
    if ok.sum() < 2:
        return float("nan")
    return float(np.polyfit(np.log(x[ok]), np.log(y[ok]), 1)[0])


# ---------------------------------------------------------------------------------------------
# The machine
# ---------------------------------------------------------------------------------------------


def _cpuinfo() -> dict:
    info: dict = {}
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return info
    for line in text.splitlines():
        key, _, value = line.partition(":")
        key = key.strip()
        if key and key not in info:
            info[key] = value.strip()
    return info


def _lscpu_max_mhz() -> float | None:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=10).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    m = re.search(r"CPU max MHz:\s*([\d.]+)", out)
    return float(m.group(1)) if m else None


def machine_info() -> dict:
    """CPU model, usable cores, clock, SIMD width and library versions, for the JSON record."""
    import jax
    import jaxlib
    import scipy

    cpu = _cpuinfo()
    flags = set(cpu.get("flags", "").split())
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:
        cores = os.cpu_count() or 1
    mhz = float(cpu["cpu MHz"]) if "cpu MHz" in cpu else None
    max_mhz = _lscpu_max_mhz()
    if "avx512f" in flags:
        simd, lanes = "avx512f", 16
    elif "avx2" in flags:
        simd, lanes = "avx2", 8
    else:
        simd, lanes = "sse", 4
    return {
        "cpu_model": cpu.get("model name", platform.processor() or "unknown"),
        "cores": cores,
        "cpu_mhz": mhz,
        "cpu_max_mhz": max_mhz,
        "simd": simd,
        "fp32_lanes": lanes,
        "fma": "fma" in flags,
        "python": platform.python_version(),
        "jax": jax.__version__,
        "jaxlib": jaxlib.__version__,
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "jax_backend": jax.default_backend(),
        "jax_devices": len(jax.devices()),
        "platform": platform.platform(),
        "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
    }


def cpu_peak(info: dict, measured: dict | None = None) -> dict:
    """FP32 FMA peak, GFLOP/s = cores × clock (GHz) × lanes × FMA units × 2, and as measured.

    The number of FMA units per core is not visible from inside a VM: the formula assumes 2
    for AVX-512 server parts (Xeon Gold/Platinum) and 1 otherwise, and reports both. The clock
    is lscpu's max MHz when given, else /proc/cpuinfo's ``cpu MHz`` (the nominal clock; turbo
    is invisible too). With ``measured`` (from :func:`measure_fma_peak`), "% of peak" is taken
    against the measured FMA throughput of all cores at once, the honest basis.
    """
    mhz = info.get("cpu_max_mhz") or info.get("cpu_mhz") or float("nan")
    base = info["cores"] * mhz / 1000.0 * info["fp32_lanes"] * 2.0
    units = 2 if info["simd"] == "avx512f" else 1
    peak = {
        "clock_mhz_used": mhz,
        "fma_units_assumed": units,
        "peak_gflops_1_fma_unit": base,
        "peak_gflops_2_fma_units": 2.0 * base,
        "peak_gflops_formula": base * units,
        "peak_gflops": base * units,
        "basis": "formula",
        "formula": "cores × GHz × fp32 lanes × FMA units × 2",
    }
    if measured and measured.get("gflops_all_cores"):
        peak.update(peak_gflops=measured["gflops_all_cores"], basis="measured", measured=measured)
    return peak


def measure_fma_peak(info: dict, iterations: int = 200_000_000) -> dict | None:
    """FP32 FMA throughput of this machine, measured: `fma_probe.c` on every core at once.

    Needs a C compiler (``cc``); returns None without one. One copy per core runs 12
    independent chains of vector FMAs from registers (the widest vectors the CPU has); their
    GFLOP/s are summed. Also returns what they imply: FMAs per cycle at the nominal clock.
    """
    import shutil
    import tempfile

    compiler = shutil.which("cc") or shutil.which("gcc")
    if compiler is None or info["simd"] not in ("avx512f", "avx2"):
        return None
    flags = ["-mavx512f"] if info["simd"] == "avx512f" else ["-DWIDTH=256", "-mavx2", "-mfma"]
    source = Path(__file__).with_name("fma_probe.c")
    with tempfile.TemporaryDirectory() as tmp:
        exe = Path(tmp) / "fma_probe"
        build = subprocess.run([compiler, "-O2", *flags, str(source), "-o", str(exe)],
                               capture_output=True, text=True)
        if build.returncode != 0:
            return None
        procs = [subprocess.Popen([str(exe), str(iterations)], stdout=subprocess.PIPE, text=True)
                 for _ in range(info["cores"])]
        outputs = [(p.communicate()[0], p.returncode) for p in procs]
        if any(code != 0 or not out.split() for out, code in outputs):
            return None  # e.g. an instruction set the CPU does not have
        per_core = [float(out.split()[0]) for out, _ in outputs]
    total = sum(per_core)
    mhz = info.get("cpu_max_mhz") or info.get("cpu_mhz")
    per_cycle = (total / info["cores"] * 1e3 / mhz / (info["fp32_lanes"] * 2.0)) if mhz else None
    return {
        "gflops_all_cores": total,
        "gflops_per_core": per_core,
        "vector_fmas_per_nominal_cycle_per_core": per_cycle,
        "probe": "benchmarks/fma_probe.c, " + " ".join(["cc", "-O2", *flags]),
        "load_average": load_average(),
    }


def describe_peak(info: dict, peak: dict) -> str:
    text = (
        f"CPU: {info['cpu_model']}, {info['cores']} cores @ {peak['clock_mhz_used']:.0f} MHz, "
        f"{info['simd']} ({info['fp32_lanes']} fp32 lanes).\n"
        f"FP32 peak = cores × GHz × lanes × FMA units × 2: "
        f"{peak['peak_gflops_1_fma_unit']:.1f} GFLOP/s with 1 FMA unit, "
        f"{peak['peak_gflops_2_fma_units']:.1f} with 2; assuming "
        f"{peak['fma_units_assumed']} → {peak['peak_gflops_formula']:.1f} GFLOP/s.\n"
    )
    if peak["basis"] == "measured":
        m = peak["measured"]
        text += (
            f"Measured ({m['probe']}, every core at once): {m['gflops_all_cores']:.1f} GFLOP/s "
            f"({', '.join(f'{g:.1f}' for g in m['gflops_per_core'])} per core; "
            f"{m['vector_fmas_per_nominal_cycle_per_core']:.2f} vector FMAs per nominal cycle: "
            f"2 FMA units at a turbo clock). % of peak below is against this.\n"
        )
    return text + (
        f"Kernel work: {FLOPS_PER_SIM_STEP} flops per simulation-step "
        f"({', '.join(f'{k} {v}' for k, v in FLOP_BREAKDOWN.items())}; FMA = 2)."
    )


# ---------------------------------------------------------------------------------------------
# Subprocesses: peak memory, cold starts, device counts
# ---------------------------------------------------------------------------------------------


_PROBE_PRELUDE = f"""
import json as _json, resource as _resource, sys as _sys
_sys.path.insert(0, {str(BENCH_DIR)!r})
def _status_kib(field):
    for line in open("/proc/self/status"):
        if line.startswith(field + ":"):
            return int(line.split()[1])
    return None
def _report(**values):
    values["ru_maxrss_kib"] = _resource.getrusage(_resource.RUSAGE_SELF).ru_maxrss
    values["vm_hwm_kib"] = _status_kib("VmHWM")
    print("PROBE-RESULT " + _json.dumps(values), flush=True)
"""


def run_probe(code: str, *, env: dict | None = None, timeout: float = 600.0) -> dict:
    """Run ``code`` in a fresh Python; it calls ``_report(**values)`` (which adds the process's
    RSS high-water: ``vm_hwm_kib`` from /proc/self/status, and ``ru_maxrss_kib``) and the values
    come back as a dict. Prefer VmHWM: Linux carries ``ru_maxrss`` over ``fork`` + ``exec``, so
    a child of a big parent reports at least the parent's RSS; VmHWM belongs to the new image.

    ``wall_s`` (process start to exit) is added. A failing child raises ``RuntimeError`` with
    the tail of its stderr.
    """
    full_env = _environment(env)
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", _PROBE_PRELUDE + code], capture_output=True,
                          text=True, env=full_env, timeout=timeout, cwd=str(REPO_DIR))
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"probe failed (rc {proc.returncode}): {proc.stderr[-2000:]}")
    for line in reversed(proc.stdout.splitlines()):
        if line.startswith("PROBE-RESULT "):
            out = json.loads(line[len("PROBE-RESULT "):])
            out["wall_s"] = wall
            return out
    raise RuntimeError(f"probe printed no result: {proc.stdout[-2000:]}")


def _environment(env: dict | None) -> dict:
    """``os.environ`` updated by ``env``; a value of ``None`` removes the variable."""
    full_env = dict(os.environ)
    for key, value in (env or {}).items():
        if value is None:
            full_env.pop(key, None)
        else:
            full_env[key] = str(value)
    return full_env


def time_command(argv: list, *, env: dict | None = None, timeout: float = 300.0) -> float:
    """Wall time in s of running ``argv`` to completion (it must exit 0)."""
    full_env = _environment(env)
    t0 = time.perf_counter()
    proc = subprocess.run(argv, capture_output=True, text=True, env=full_env, timeout=timeout,
                          cwd=str(REPO_DIR))
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(map(str, argv))} failed: {proc.stderr[-2000:]}")
    return wall


def qcm_jax_command() -> list:
    """The ``qcm-jax`` console script beside this Python, else ``python -m qcm_jax``."""
    script = Path(sys.executable).parent / "qcm-jax"
    return [str(script)] if script.exists() else [sys.executable, "-m", "qcm_jax"]


# ---------------------------------------------------------------------------------------------
# Output
# ---------------------------------------------------------------------------------------------


def _plain(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    if isinstance(obj, np.generic):
        return _plain(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None  # strict JSON has no NaN/inf
    return obj


def write_json(path: Path | str, obj: Any) -> Path:
    """Write ``obj`` as indented strict JSON (NaN → null), atomically (temp file + rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        json.dump(_plain(obj), f, indent=2, allow_nan=False)
        f.write("\n")
    os.replace(tmp, path)
    return path


def table(headers: list, rows: list) -> str:
    """A GitHub-markdown table (also readable on a terminal)."""
    cells = [[str(h) for h in headers]] + [[_cell(v) for v in r] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]
    lines = ["| " + " | ".join(c.rjust(w) for c, w in zip(r, widths)) + " |" for r in cells]
    lines.insert(1, "|" + "|".join("-" * (w + 1) + ":" for w in widths) + "|")
    return "\n".join(lines)


def _cell(v: Any) -> str:
    if isinstance(v, str):
        return v
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    if isinstance(v, (int, np.integer)):
        return f"{int(v):,}"
    v = float(v)
    if v == 0:
        return "0"
    if abs(v) >= 1e5:
        return f"{v:.3g}"
    if abs(v) >= 100:
        return f"{v:,.0f}"
    if abs(v) >= 1:
        return f"{v:.3g}"
    return f"{v:.3g}"


def si(v: float) -> str:
    """1.2e6 → '1.2M' (for throughput columns)."""
    if v is None or not math.isfinite(v):
        return "–"
    for factor, suffix in ((1e12, "T"), (1e9, "G"), (1e6, "M"), (1e3, "k")):
        if abs(v) >= factor:
            return f"{v / factor:.3g}{suffix}"
    return f"{v:.3g}"


# ---------------------------------------------------------------------------------------------
# Environments of cold-start runs, load, ports
# ---------------------------------------------------------------------------------------------

CACHE_VARS = ("JAX_COMPILATION_CACHE_DIR", "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS",
              "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES")


def no_cache_env() -> dict:
    """Env overrides (for ``time_command``/``run_probe``) that remove any compilation cache."""
    return {v: None for v in CACHE_VARS}


def persistent_cache_env(cache_dir: Path | str) -> dict:
    """Env overrides that cache every compiled program in ``cache_dir`` (no size/time floor)."""
    return {"JAX_COMPILATION_CACHE_DIR": str(cache_dir),
            "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
            "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0"}


def load_average() -> list | None:
    """The 1-, 5- and 15-minute load averages (a busy machine explains noisy timings)."""
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:
        return None


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (bound to 0, then released)."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def spawn_probe(code: str, *, env: dict | None = None) -> subprocess.Popen:
    """Start ``code`` in a fresh Python like :func:`run_probe`, without waiting (for probes
    that must run at the same time, e.g. the processes of one ``jax.distributed`` job)."""
    return subprocess.Popen([sys.executable, "-c", _PROBE_PRELUDE + code],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=_environment(env), cwd=str(REPO_DIR))


def collect_probe(proc: subprocess.Popen, timeout: float) -> dict:
    """Wait for a :func:`spawn_probe` child; its ``_report`` values as a dict.

    Raises:
        subprocess.TimeoutExpired: still running after ``timeout`` s (it is killed first).
        RuntimeError: it failed or printed no result.
    """
    try:
        stdout, stderr = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        raise
    if proc.returncode != 0:
        raise RuntimeError(f"probe failed (rc {proc.returncode}): {stderr[-2000:]}")
    for line in reversed(stdout.splitlines()):
        if line.startswith("PROBE-RESULT "):
            return json.loads(line[len("PROBE-RESULT "):])
    raise RuntimeError(f"probe printed no result: {stdout[-2000:]}")
