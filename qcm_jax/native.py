"""The time-domain kernel as a compiled CPU custom call (``jax.ffi``), built on first use.

XLA:CPU compiles :func:`qcm_jax.kernel.batch_metrics`'s ``lax.scan`` body into one loop per
carried array, so every time step reloads the whole state and every per-design coefficient
(measured: ~8 % of the CPU's FMA peak). ``csrc/recurrence.cc`` runs the same recurrence with
the state of one SIMD vector of simulations (each its own coefficients and road) held in
registers through all time steps, on every core (~4× faster on one core, 6–7× with a thread per
core on the 2-core test machine, about half the FMA peak; bit-identical results;
benchmarks/README.md).

The library is compiled once per system shape (states, outputs, nonzero pattern of C) with the
machine's C++ compiler (``$CXX``, else ``c++``/``g++``/``clang++``) against the FFI headers that
ship with jaxlib, and kept in ``$QCM_JAX_NATIVE_DIR`` (default ``~/.cache/qcm_jax/native``;
about 3 s the first time, a file load afterwards). Where there is no compiler, or the backend
is not a CPU, :func:`available` says why and the ``lax.scan`` kernel runs instead.

Which kernel runs: ``QCM_JAX_KERNEL`` = ``auto`` (default: this one on CPU when it builds),
``native`` (this one or an error) or ``scan``; the ``kernel=`` argument of
:func:`qcm_jax.simulate.simulate` overrides it. Threads per call: the cores this process may
use divided by its CPU devices, or ``QCM_JAX_THREADS`` (e.g. several processes on one host
without CPU pinning). Neither changes a single bit of the results.
"""

from __future__ import annotations

import atexit
import ctypes
import functools
import hashlib
import os
import platform
import shlex
import shutil
import signal
import stat
import subprocess
import tempfile
import threading
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from qcm_jax import programs

__all__ = ["KERNELS", "ENV_KERNEL", "ENV_DIR", "ENV_THREADS", "available", "check_environment",
           "resolve", "recurrence", "threads"]

KERNELS = ("auto", "native", "scan")
ENV_KERNEL = "QCM_JAX_KERNEL"
ENV_DIR = "QCM_JAX_NATIVE_DIR"
ENV_THREADS = "QCM_JAX_THREADS"
_SOURCE = Path(__file__).with_name("csrc") / "recurrence.cc"
# -ffp-contract=fast: the lax.scan kernel's `s + a * x` is fused into one FMA by XLA:CPU (its
# LLVM backend allows FP-op fusion), and bit-identity needs the same rounding here. Compilers
# differ in their default (g++: fast for C++; clang, Apple's too: on, within one expression
# only), so it is pinned. Measured with g++ 12 on the test machine: with =fast every
# native-vs-scan test in tests/test_native.py is bit-identical, with =off 4 of them are not.
_FLAGS = ("-O3", "-std=c++17", "-shared", "-fPIC", "-w", "-ffp-contract=fast")
BUILD_TIMEOUT_S = 60.0  # all attempts together; a build takes ~3 s, a hung compiler forever
_FAILED: dict = {}  # build failures by defines, remembered: a missing compiler is looked for once


class NativeError(RuntimeError):
    """The native kernel cannot be built or loaded here (the message says why)."""


def resolve(kernel: str | None, platform_name: str | None = None) -> str:
    """``"native"`` or ``"scan"``: the kernel that ``kernel`` (or ``$QCM_JAX_KERNEL``) selects.

    Raises:
        ValueError: an unknown name, or ``"native"`` where it cannot run (the reason is given).
    """
    name = kernel if kernel is not None else os.environ.get(ENV_KERNEL, "auto") or "auto"
    if name not in KERNELS:
        source = "kernel" if kernel is not None else ENV_KERNEL
        raise ValueError(f"{source} = {name!r}: expected one of {', '.join(KERNELS)}")
    if name == "scan":
        return "scan"
    why = _unavailable(platform_name or jax.default_backend())
    if why is None:
        return "native"
    if name == "native":
        raise ValueError(f"kernel = 'native': not available here ({why}); use 'scan' or 'auto'")
    return "scan"


def available(platform_name: str | None = None) -> tuple[bool, str]:
    """(can the native kernel run on this backend, a one-line reason)."""
    why = _unavailable(platform_name or jax.default_backend())
    return why is None, why or "built and loaded"


def _unavailable(platform_name: str) -> str | None:
    if platform_name != "cpu":
        return f"backend is {platform_name}, the native kernel is CPU only"
    if not hasattr(jax, "ffi") or not hasattr(jax.ffi, "include_dir"):
        return f"jax {jax.__version__} has no jax.ffi (it needs a newer jax)"
    try:
        _library(4, 3, 0x53F, 0x20)  # the unweighted quarter car: every shape builds alike
    except NativeError as err:
        return str(err)
    return None



def check_environment() -> None:
    """Raise ``ValueError`` naming the variable if ``QCM_JAX_KERNEL`` or ``QCM_JAX_THREADS`` is
    set to something unusable (touches nothing of JAX: safe before devices are set up)."""
    name = os.environ.get(ENV_KERNEL)
    if name and name not in KERNELS:
        raise ValueError(f"{ENV_KERNEL} = {name!r}: expected one of {', '.join(KERNELS)}")
    _threads_from_env()


def _threads_from_env() -> int | None:
    text = os.environ.get(ENV_THREADS)
    if not text:
        return None
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1 or n > 4096:
        raise ValueError(f"{ENV_THREADS} = {text!r}: expected a whole number in [1, 4096]")
    return n


def threads() -> int:
    """Threads one call uses: ``$QCM_JAX_THREADS`` if set, else the cores this process may run
    on (its CPU affinity, which schedulers such as SLURM set) shared by its CPU devices."""
    n = _threads_from_env()
    if n is not None:
        return n
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cores = os.cpu_count() or 1
    return max(1, cores // max(1, jax.local_device_count("cpu")))


def recurrence(coef, roads, road_of, sizes, system_of=None, *, n_states: int, n_outputs: int,
               c_mask: int, damper_mask: int = 0):
    """Run the kernel: statistics ``(n_outputs + 3, n_sims)``.

    Args:
        coef: ``(K, n_systems)`` rows A_d (row-major), A_d B_1 + B_0, B_1, C (row-major, zeros
            where ``c_mask`` has no bit), C B_1 + D, F_dyn's coefficient of
            u_{k+1} − u_{k−1} (c_p/2dt), F_stat; K = n² + 2n + m·n + m + 2: one column per
            system (a design on a vehicle at a time step).
        roads: ``(n_roads, T)`` input samples, the same dtype (float32 or float64).
        road_of: ``(n_sims,)`` int32, the row of ``roads`` each simulation drives.
        system_of: ``(n_sims,)`` int32, the column of ``coef`` each simulation runs; None:
            simulation s runs column s (``n_systems = n_sims``). A simulation's numbers are
            those of its own column and road, whatever the other lanes run.
        sizes: ``(2,)`` int32 (n_settle, n_valid): samples advanced but not measured, and
            samples used (≤ T; the rest of each row is never read). Data, not attributes: a
            new step count compiles nothing.
        c_mask: bit ``m * n_states + j`` set where C[m, j] is structurally nonzero.
        damper_mask: the bits of ``c_mask`` that are nonzero only with a tyre damper: a vector
            of lanes whose damper terms are all zero skips them (and the previous sample).

    Returns:
        Σ y_m² for each output, max |F_dyn|, the count of samples with F_dyn < −F_stat and
        max |travel| (output 2).
    """
    dtype = np.dtype(coef.dtype)
    programs.note_native((n_states, n_outputs, c_mask, damper_mask))
    name = _library(n_states, n_outputs, c_mask, damper_mask)[
        {np.float32: 0, np.float64: 1}[dtype.type]]
    if system_of is None:
        system_of = jnp.arange(coef.shape[1], dtype=np.int32)
    shape = (n_outputs + 3, road_of.shape[0])
    call = jax.ffi.ffi_call(name, jax.ShapeDtypeStruct(shape, dtype), vmap_method="sequential")
    return call(roads, road_of, system_of, coef, sizes, threads=np.int64(threads()))


_LOADED: dict = {}
_LOAD_LOCK = threading.Lock()


@functools.lru_cache(maxsize=None)
def _library(n_states: int, n_outputs: int, c_mask: int, damper_mask: int = 0
             ) -> tuple[str, str]:
    """Build (or find) and register the library of one system shape; its two target names.

    Once per process and shape, whichever threads ask at once (``reproduce`` traces NSGA-II's
    generation beside its sweep): registering a target twice is not allowed.
    """
    key = (n_states, n_outputs, c_mask, damper_mask)
    with _LOAD_LOCK:
        if key not in _LOADED:
            _LOADED[key] = _load_library(*key)
        return _LOADED[key]


def _load_library(n_states: int, n_outputs: int, c_mask: int, damper_mask: int
                  ) -> tuple[str, str]:
    defines = (f"-DQCM_N={n_states}", f"-DQCM_M={n_outputs}", f"-DQCM_CMASK={c_mask:#x}ULL",
               f"-DQCM_DMASK={damper_mask:#x}ULL")
    if defines in _FAILED:
        raise NativeError(_FAILED[defines])
    try:
        path = _build(defines)
    except NativeError as err:
        _FAILED[defines] = str(err)
        raise
    try:
        lib = ctypes.cdll.LoadLibrary(str(path))
    except OSError as err:
        raise NativeError(f"cannot load {path}: {err}") from None
    tag = f"{n_states}_{n_outputs}_{c_mask:x}_{damper_mask:x}"
    names = (f"qcm_recurrence_f32_{tag}", f"qcm_recurrence_f64_{tag}")
    for name, symbol in zip(names, (lib.QcmRecurrenceF32, lib.QcmRecurrenceF64)):
        jax.ffi.register_ffi_target(name, jax.ffi.pycapsule(symbol), platform="cpu")
    return names


def _compiler() -> tuple[str, ...]:
    """The compiler's command: ``$CXX`` split as a shell would (``ccache g++`` is a program
    and its first argument), else the first of ``c++``, ``g++``, ``clang++`` on the PATH."""
    candidates = []
    cxx = os.environ.get("CXX", "").strip()
    if cxx:
        try:
            candidates.append(tuple(shlex.split(cxx)))
        except ValueError:  # unbalanced quotes: not a command we can run
            pass
    candidates += [(name,) for name in ("c++", "g++", "clang++")]
    for program, *rest in filter(None, candidates):
        found = shutil.which(program)
        if found:
            return (found, *rest)
    raise NativeError("no C++ compiler found (set CXX, or install g++ or clang++)")


def _cache_dir() -> Path:
    """``$QCM_JAX_NATIVE_DIR``, else ``~/.cache/qcm_jax/native``; where neither is writable,
    one private folder per user in the temporary folder (so that the next process finds the
    library), and only where that cannot be trusted a new one removed when the process ends."""
    where = os.environ.get(ENV_DIR) or str(Path.home() / ".cache" / "qcm_jax" / "native")
    try:
        Path(where).mkdir(parents=True, exist_ok=True)
        if os.access(where, os.W_OK):
            return Path(where)
    except OSError:
        pass
    private = Path(tempfile.gettempdir()) / f"qcm_jax-native-{os.getuid()}"
    try:
        private.mkdir(mode=0o700, exist_ok=True)
        if _is_private(private):
            return private
    except OSError:
        pass
    # A shared temporary folder could hold someone else's library: never load from one.
    fresh = tempfile.mkdtemp(prefix="qcm_jax-native-")
    atexit.register(shutil.rmtree, fresh, ignore_errors=True)  # a loaded library stays mapped
    return Path(fresh)


def _is_private(folder: Path) -> bool:
    """A real folder (no link), ours, that nobody else may write into."""
    info = folder.lstat()
    return (stat.S_ISDIR(info.st_mode) and info.st_uid == os.getuid()
            and not info.st_mode & (stat.S_IWGRP | stat.S_IWOTH))


def _run_tool(cmd: list[str], timeout: float) -> tuple[int, str, str]:
    """(exit status, stdout, stderr) of ``cmd``; the whole process group is killed when
    ``timeout`` s pass (a compiler driver's own children included, which would otherwise keep
    the pipes open), and ``subprocess.TimeoutExpired`` raised."""
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        out, err = proc.communicate(timeout=max(timeout, 0.1))
    except BaseException:  # the time-out, or Ctrl-C (which no longer reaches the group)
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except OSError:  # already gone
            pass
        proc.communicate()
        raise
    return proc.returncode, out, err


@functools.lru_cache(maxsize=None)
def _compiler_version(cxx: tuple[str, ...]) -> str:
    """What ``cxx --version`` prints (part of the cache key: an upgraded compiler rebuilds)."""
    try:
        code, out, err = _run_tool([*cxx, "--version"], timeout=min(10.0, BUILD_TIMEOUT_S))
    except subprocess.TimeoutExpired:
        raise NativeError(f"{shlex.join(cxx)} --version did not answer (a hung compiler?)"
                          ) from None
    except OSError as err:
        raise NativeError(f"cannot run {shlex.join(cxx)}: {err}") from None
    return f"{code}\n{out}{err}"


def _cpu_signature() -> str:
    """What ``-march=native`` depends on: the CPU's model and flags (Linux), else its name."""
    try:
        with open("/proc/cpuinfo") as f:
            lines = [ln for ln in f if ln.startswith(("model name", "flags", "Features"))]
        return "".join(sorted(set(lines)))
    except OSError:
        return platform.processor() + platform.machine()


def _build(defines: tuple[str, ...]) -> Path:
    """Compile ``csrc/recurrence.cc`` with ``defines`` unless an identical build is cached."""
    import jaxlib

    cxx = _compiler()
    include = jax.ffi.include_dir()
    source = _SOURCE.read_bytes()
    key = hashlib.sha256(b"\0".join(
        [source, shlex.join(cxx).encode(), _compiler_version(cxx).encode(),
         " ".join(_FLAGS + defines).encode(), jaxlib.__version__.encode(),
         _cpu_signature().encode()])).hexdigest()[:16]
    target = _cache_dir() / f"recurrence-{key}.so"
    if target.exists():
        return target
    tmp = target.with_name(f"{target.name}.{os.getpid()}.tmp")
    errors = []
    deadline = time.monotonic() + BUILD_TIMEOUT_S
    for arch in (("-march=native",), ()):  # some compilers (older clang on ARM) lack it
        cmd = [*cxx, *_FLAGS, *arch, *defines, "-I", include, str(_SOURCE), "-o", str(tmp)]
        try:
            code, _out, err = _run_tool(cmd, timeout=deadline - time.monotonic())
        except subprocess.TimeoutExpired:
            errors.append(f"no result after {BUILD_TIMEOUT_S:g} s (gave up)")
            break  # a hung compiler hangs again: do not wait a second time
        except OSError as exc:
            errors.append(str(exc))
            continue
        if code == 0:
            os.replace(tmp, target)  # atomic: concurrent builders never see a partial file
            return target
        lines = err.strip().splitlines()
        errors.append(lines[-1] if lines else f"exit status {code}")
    tmp.unlink(missing_ok=True)
    raise NativeError(f"building the native kernel with {shlex.join(cxx)} failed: {errors[-1]}")
