"""The CLI's persistent compilation cache really stores programs (a size-bounded JAX cache is
disabled, with only a warning, when its file locking is missing)."""

import os
import subprocess
import sys

import numpy as np
import pytest


def test_cli_fills_the_persistent_cache(tmp_path):
    cache = tmp_path / "xla"
    env = {**os.environ, "QCM_JAX_CACHE_DIR": str(cache)}
    run = subprocess.run([sys.executable, "-m", "qcm_jax", "simulate", "--fn", "1", "--xi", "0.2",
                          "--length", "20", "--out", str(tmp_path / "o"), "--quiet"],
                         env=env, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert "filelock" not in run.stderr
    assert cache.is_dir()
    # the driver's programs (coefficients, roads, kernel) as whole executables, in programs/
    # (qcm_jax.programs); what else compiled, in JAX's own entries
    kept = list((cache / "programs").glob("*.exe"))
    assert len(kept) >= 3, sorted(p.name for p in cache.rglob("*"))


def test_an_entry_left_without_its_access_time_does_not_stop_the_cache(tmp_path):
    # A process killed between JAX's two writes of an entry (KEY-cache, then KEY-atime) left a
    # cache in which every later write failed silently (JAX reads every entry's access time
    # before it writes): enable() gives such an entry its access time back.
    cache = tmp_path / "xla"
    cache.mkdir()
    (cache / "jit_orphan-0123-cache").write_bytes(b"\0" * 64)
    code = ("import jax, jax.numpy as jnp; from qcm_jax import compilation_cache as c; "
            f"c.enable({str(cache)!r}); jax.jit(lambda x: jnp.sin(x) * 3.5)(jnp.ones(3))")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 0, run.stderr
    assert (cache / "jit_orphan-0123-atime").exists()
    written = [p.name for p in cache.iterdir() if p.name.startswith("jit__lambda")]
    assert any(n.endswith("-cache") for n in written), sorted(p.name for p in cache.iterdir())


_PROGRAM_RUN = """
import sys, numpy as np, jax
from jax import monitoring
traced = []
monitoring.register_event_duration_secs_listener(
    lambda name, secs, **kw: traced.append(1) if name.endswith("jaxpr_trace_duration") else None)
import qcm_jax as q
from qcm_jax import compilation_cache
from qcm_jax.types import Scenario
compilation_cache.enable(sys.argv[1])
m = q.simulate(Scenario()._replace(speed=20.0), [9870.0, 20000.0], [534.0, 900.0],
                      [0, 3])
np.save(sys.argv[2], np.stack([np.asarray(f, np.float64) for f in m]))
print(len(traced))
"""


def _program_run(cache, out, **env):
    run = subprocess.run([sys.executable, "-c", _PROGRAM_RUN, str(cache), str(out)],
                         capture_output=True, text=True, timeout=300, env={**os.environ, **env})
    assert run.returncode == 0, run.stderr
    return int(run.stdout.split()[-1])


def test_a_warm_process_runs_kept_programs_without_tracing_them(tmp_path):
    # qcm_jax.programs: the first process traces, compiles and keeps the driver's programs
    # (coefficients, the road's phases, spectrum and layout, kernel); the next traces nothing
    # and gets the same bits;
    # a damaged entry is compiled again, never an error.
    cache = tmp_path / "xla"
    # JAX's own cache first (QCM_JAX_PROGRAMS=off): a program kept later must be compiled
    # afresh, since an executable read back from JAX's cache serializes without its kernels
    assert _program_run(cache, tmp_path / "z.npy", QCM_JAX_PROGRAMS="off") >= 3
    assert not (cache / "programs").exists()
    first = _program_run(cache, tmp_path / "a.npy")
    assert first >= 3
    kept = sorted((cache / "programs").glob("*.exe"))
    assert len(kept) >= 3
    assert _program_run(cache, tmp_path / "b.npy") == 0
    np.testing.assert_array_equal(np.load(tmp_path / "a.npy"), np.load(tmp_path / "b.npy"))
    np.testing.assert_array_equal(np.load(tmp_path / "a.npy"), np.load(tmp_path / "z.npy"))
    kept[0].write_bytes(b"not a program")
    # that one program traced again, the others loaded (JAX 0.10 counts one trace for it;
    # 0.7 also counts the jnp functions it calls, each a jit of its own there)
    again = _program_run(cache, tmp_path / "c.npy")
    assert 1 <= again < first
    np.testing.assert_array_equal(np.load(tmp_path / "a.npy"), np.load(tmp_path / "c.npy"))


def test_a_program_key_is_the_same_in_every_process_and_says_what_shapes_it():
    from qcm_jax import programs

    code = ("from qcm_jax import programs; "
            "print(programs._environment(), programs._trace_context())")
    first, second = (subprocess.run([sys.executable, "-c", code], capture_output=True,
                                    text=True, timeout=300).stdout.strip() for _ in range(2))
    assert first and first == second  # no object addresses, nothing of the moment
    x64 = subprocess.run([sys.executable, "-c", "import jax; jax.config.update("
                          "'jax_enable_x64', True); " + code], capture_output=True, text=True,
                         timeout=300).stdout.strip()
    assert x64 and x64 != first  # the tracing configuration is in the key
    assert programs._stable(("foh", np.dtype(np.float32), 3, None)) == programs._stable(
        ("foh", np.dtype(np.float32), 3, None))
    with pytest.raises(programs._NotStable):
        programs._stable(lambda x: x)  # a function without a cache_key: not kept on disk
    assert programs._aval(np.zeros((2, 3), np.float32)) != programs._aval(
        np.zeros((2, 3), np.float64))
    assert programs._aval(1.0) != programs._aval(np.float32(1.0))


_OPTIMIZE_RUN = """
import sys, logging, re, jax
traced = []
class H(logging.Handler):
    def emit(self, rec):
        # "Finished tracing _run_chunk for jit" (JAX 0.10), "... + transforming _run_chunk
        # for pjit" (0.7)
        if re.match(r"Finished tracing (\\+ transforming )?_run_chunk\\w* for ",
                    rec.getMessage()):
            traced.append(1)
jax.config.update("jax_log_compiles", True)
logging.getLogger("jax").addHandler(H())
from qcm_jax.cli import main
rc = main(["optimize", "--length", "30", "--pop", "8", "--generations", "2", "--no-grid",
           "--no-figures", "--no-polish", "--quiet", "--out", sys.argv[1], "--force"])
print(rc, len(traced))
"""


def test_nsga2_generation_of_the_suspension_problem_is_kept(tmp_path):
    # The suspension objective carries its problem's structure as cache_key, so NSGA-II's
    # compiled generation is kept: a second process does not trace it, and finds the same front.
    env = {**os.environ, "QCM_JAX_CACHE_DIR": str(tmp_path / "xla")}

    def run(out):
        done = subprocess.run([sys.executable, "-c", _OPTIMIZE_RUN, str(tmp_path / out)],
                              capture_output=True, text=True, timeout=300, env=env)
        assert done.returncode == 0, done.stderr
        return [int(v) for v in done.stdout.split()[-2:]]

    assert run("a") == [0, 1]
    assert list((tmp_path / "xla" / "programs").glob("_run_chunk-*.exe"))
    assert run("b") == [0, 0]
    front = [(tmp_path / out / "pareto.csv").read_bytes() for out in ("a", "b")]
    assert front[0] == front[1]
