"""The compiled CPU kernel (qcm_jax.native) against the lax.scan kernel, and its plumbing."""

import functools
import os
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qcm_jax import native
from qcm_jax import road as road_lib
from qcm_jax.kernel import _c_structure, _lanes_vehicle, batch_metrics
from qcm_jax.simulate import Scenario, _blocked_pack, simulate, simulate_lanes
from qcm_jax.vehicle import stiffness_damping

PAPER = Scenario()
HAS_COMPILER = any(shutil.which(c) for c in ("c++", "g++", "clang++"))
needs_native = pytest.mark.skipif(not HAS_COMPILER, reason="no C++ compiler on this machine")


def _designs(n, seed=0):
    rng = np.random.default_rng(seed)
    return stiffness_damping(250.0, rng.uniform(0.5, 8.0, n), rng.uniform(0.05, 1.0, n))


def test_native_builds_where_a_compiler_exists():
    ok, why = native.available("cpu")
    assert ok == HAS_COMPILER, why


@needs_native
@pytest.mark.parametrize("comfort, transient, dtype", [
    ("unweighted", "include", np.float32), ("unweighted", "discard", np.float64),
    ("weighted", "include", np.float64), ("weighted", "discard", np.float32)])
def test_native_equals_scan_bit_for_bit(comfort, transient, dtype):
    # Two independent codes (XLA's compilation of the scan, the hand-written C++) of the same
    # arithmetic in the same order: every metric and status identical, NaN-free.
    sc = PAPER._replace(comfort=comfort, transient=transient,
                        road=PAPER.road._replace(length=40.0))
    k_s, b_s = _designs(37)
    got = simulate(sc, k_s, b_s, [0, 3, 5], dtype=dtype, kernel="native")
    ref = simulate(sc, k_s, b_s, [0, 3, 5], dtype=dtype, kernel="scan")
    for name, a, b in zip(got._fields, got, ref):
        np.testing.assert_array_equal(a, b, err_msg=name)
    assert np.isfinite(got.acc_rms).all() and (got.liftoff_fraction >= 0).all()


def _inputs(k_s, b_s, sc, dtype=np.float32):
    """Packed coefficients from the driver's compiled program (the one simulate runs, compiled
    already) and the nonzero mask of C."""
    veh = _lanes_vehicle(sc.vehicle, (len(k_s),), dtype)
    pack = _blocked_pack(veh, np.asarray(k_s, dtype), np.asarray(b_s, dtype),
                         np.asarray(sc.dt, dtype), hold=sc.hold, comfort=sc.comfort,
                         dtype=np.dtype(dtype))
    mask = sum(1 << i for i, nz in enumerate(_c_structure(sc.comfort).ravel()) if nz)
    return pack, mask


@needs_native
def test_native_result_independent_of_batch_position_roads_and_threads(monkeypatch):
    # Any number of simulations (partial SIMD vectors included), any mix of roads (a block on
    # one road takes the broadcast path, a mixed block the gathered tile: same numbers), any
    # thread count, any buffer length past n_valid: a simulation's numbers are its own. (The
    # inputs are made once and sliced: this checks the kernel, not the coefficients or roads.)
    sc = PAPER._replace(road=PAPER.road._replace(length=30.0))
    pack, mask = _inputs(*_designs(37, seed=1), sc)
    roads = np.asarray(road_lib.road_samples(sc.road, np.arange(3), sc.speed, sc.dt))
    n_t = roads.shape[1]

    def stats(cols, road_of, table=roads, sizes=(7, n_t), by_index=False):
        # by_index: the whole table, each lane reading its column (system_of), instead of a
        # copy of the lanes' columns
        coef = pack if by_index else pack[:, cols]
        system = jnp.asarray(np.arange(37)[cols], jnp.int32) if by_index else None
        out = native.recurrence(jnp.asarray(coef), jnp.asarray(table),
                                jnp.asarray(road_of, jnp.int32), jnp.asarray(sizes, jnp.int32),
                                system, n_states=4, n_outputs=3, c_mask=mask)
        return np.asarray(out)

    # Reference: every simulation alone (one lane, one road).
    ref = np.stack([np.stack([stats([d], [r])[:, 0] for d in range(37)], -1) for r in range(3)],
                   1)  # (6, roads, designs)
    grid_of = np.repeat(np.arange(3), 37)
    cols = np.tile(np.arange(37), 3)
    for threads in (1, 2, 5):
        monkeypatch.setattr(native, "threads", lambda t=threads: t)
        np.testing.assert_array_equal(stats(cols, grid_of), ref.reshape(6, -1))
        mixed = np.random.default_rng(threads).permutation(cols.size)
        np.testing.assert_array_equal(stats(cols[mixed], grid_of[mixed]),
                                      ref.reshape(6, -1)[:, mixed])
        np.testing.assert_array_equal(stats(cols[mixed], grid_of[mixed], by_index=True),
                                      ref.reshape(6, -1)[:, mixed])
        np.testing.assert_array_equal(stats(slice(20, 25), [2] * 5), ref[:, 2, 20:25])
    longer = np.pad(roads, ((0, 0), (0, 100)), constant_values=np.nan)
    np.testing.assert_array_equal(stats(cols, grid_of, longer), ref.reshape(6, -1))


@needs_native
def test_native_reports_divergence_per_simulation():
    # A negative damping makes the car unstable: that simulation, and only it, goes non-finite.
    sc = PAPER._replace(road=PAPER.road._replace(length=30.0))
    k_s, b_s = _designs(3, seed=2)
    b_s = np.array(b_s, float)
    b_s[1] = -60000.0
    roads = road_lib.road_samples(sc.road, np.arange(2), sc.speed, sc.dt, dtype=np.float32)
    # Through the driver's programs (simulate's, compiled already: the kernel is the point).
    m = simulate_lanes(sc, k_s, b_s, np.asarray(roads), kernel="native")
    assert (np.asarray(m.status)[:, 1] == 1).all()
    assert (np.asarray(m.status)[:, [0, 2]] == 0).all()
    assert np.isfinite(np.asarray(m.acc_rms)[:, [0, 2]]).all()


@needs_native
@pytest.mark.slow  # > 15 s; covered in CI by the cheaper tests beside it
def test_native_derivatives_equal_the_scan_kernel():
    # The native kernel takes its derivatives from the scan kernel: forward and reverse mode
    # must give the scan kernel's numbers, and both must match central differences in float64.
    sc = PAPER._replace(road=PAPER.road._replace(length=10.0))
    k_s, b_s = (jnp.asarray(a, jnp.float64) for a in _designs(4, seed=3))
    roads = road_lib.road_samples(sc.road, np.arange(2), sc.speed, sc.dt, dtype=np.float64)

    @functools.partial(jax.jit, static_argnums=1)
    def loss(k, kernel):
        m = batch_metrics(sc, k, b_s, roads, dtype=np.float64, kernel=kernel)
        return jnp.sum(m.acc_rms * m.fdyn_rms)

    g_native = jax.jit(jax.grad(loss), static_argnums=1)(k_s, "native")
    g_scan = jax.jit(jax.grad(loss), static_argnums=1)(k_s, "scan")
    np.testing.assert_allclose(g_native, g_scan, rtol=1e-12)
    tangent = jnp.ones_like(k_s)
    _, t_native = jax.jvp(lambda k: loss(k, "native"), (k_s,), (tangent,))
    np.testing.assert_allclose(t_native, jnp.sum(g_scan), rtol=1e-10)
    h = 1e-3 * k_s
    fd = (np.array([loss(k_s.at[i].add(h[i]), "native") - loss(k_s.at[i].add(-h[i]), "native")
                    for i in range(4)]) / (2 * h))
    np.testing.assert_allclose(g_native, fd, rtol=1e-5)


def test_resolve_names_and_fallbacks(monkeypatch):
    monkeypatch.delenv(native.ENV_KERNEL, raising=False)
    assert native.resolve("scan") == "scan"
    with pytest.raises(ValueError, match=r"kernel = 'fast': expected one of auto, native, scan"):
        native.resolve("fast")
    monkeypatch.setenv(native.ENV_KERNEL, "quick")
    with pytest.raises(ValueError, match="QCM_JAX_KERNEL = 'quick'"):
        native.resolve(None)
    monkeypatch.setenv(native.ENV_KERNEL, "scan")
    assert native.resolve(None) == "scan"
    # Not a CPU: auto falls back, native is an error that says why.
    assert native.resolve("auto", "gpu") == "scan"
    with pytest.raises(ValueError, match="backend is gpu"):
        native.resolve("native", "gpu")
    with pytest.raises(ValueError, match="kernel = 'turbo'"):
        simulate(PAPER, [2.0e4], [1.0e3], kernel="turbo")


def test_failed_build_is_one_clear_error(monkeypatch, tmp_path):
    monkeypatch.setenv(native.ENV_DIR, str(tmp_path))
    monkeypatch.setattr(native, "_compiler", lambda: ("/bin/false",))
    with pytest.raises(native.NativeError, match="building the native kernel with /bin/false "
                                                 "failed: exit status 1"):
        native._build(("-DQCM_N=4", "-DQCM_M=3", "-DQCM_CMASK=0x51fULL", "-DQCM_ROADS=2"))
    assert not list(tmp_path.iterdir())  # no partial library left behind

    def none():
        raise native.NativeError("no C++ compiler found (set CXX, or install g++ or clang++)")

    monkeypatch.setattr(native, "_compiler", none)
    with pytest.raises(native.NativeError, match=r"no C\+\+ compiler"):
        native._build(("-DQCM_N=4",))


def test_build_is_cached_by_content(monkeypatch, tmp_path):
    # A stand-in compiler that writes its -o file (a real build is ~3 s and proves nothing
    # more here: tests/test_native_build.py checks what the real command line holds).
    cache, fake = tmp_path / "cache", tmp_path / "fakecxx"
    fake.write_text('#!/bin/sh\nif [ "$1" = "--version" ]; then echo fake 1.0; exit 0; fi\n'
                    'while [ $# -gt 0 ]; do [ "$1" = "-o" ] && echo built > "$2"; shift; done\n')
    fake.chmod(0o755)
    monkeypatch.setenv("CXX", str(fake))
    monkeypatch.setenv(native.ENV_DIR, str(cache))
    defines = ("-DQCM_N=4", "-DQCM_M=3", "-DQCM_CMASK=0x51fULL", "-DQCM_ROADS=2")
    first = native._build(defines)
    assert first.parent == cache and first.read_text() == "built\n"

    def no_compiling(*args, **kwargs):
        raise AssertionError("rebuilt a cached library")

    monkeypatch.setattr(native, "_run_tool", no_compiling)
    assert native._build(defines) == first


def test_a_failed_build_is_not_retried(monkeypatch):
    calls = []

    def failing(defines):
        calls.append(defines)
        raise native.NativeError("no C++ compiler found (set CXX, or install g++ or clang++)")

    monkeypatch.setattr(native, "_build", failing)
    monkeypatch.setattr(native, "_FAILED", {})
    for _ in range(3):  # a shape no other test builds, so nothing is cached for it yet
        with pytest.raises(native.NativeError, match="no C"):
            native._library(99, 3, 0x1)
    assert len(calls) == 1


def test_thread_count_from_the_environment(monkeypatch):
    monkeypatch.setenv(native.ENV_THREADS, "3")
    assert native.threads() == 3
    for bad in ("0", "two", "-1", "1.5"):
        monkeypatch.setenv(native.ENV_THREADS, bad)
        with pytest.raises(ValueError, match=f"QCM_JAX_THREADS = '{bad}'"):
            native.check_environment()
    monkeypatch.delenv(native.ENV_THREADS)
    assert 1 <= native.threads() <= (os.cpu_count() or 1)


@needs_native
def test_native_refuses_an_index_out_of_range():
    # A road row or a coefficient column past the table is the kernel's error, never a read
    # of memory that is not the caller's.
    sc = PAPER._replace(road=PAPER.road._replace(length=30.0))
    pack, mask = _inputs(*_designs(3, seed=3), sc)
    roads = jnp.asarray(road_lib.road_samples(sc.road, np.arange(2), sc.speed, sc.dt))
    sizes = jnp.asarray([0, roads.shape[1]], jnp.int32)

    def run(road_of, system):
        return np.asarray(native.recurrence(
            jnp.asarray(pack), roads, jnp.asarray(road_of, jnp.int32), sizes,
            jnp.asarray(system, jnp.int32), n_states=4, n_outputs=3, c_mask=mask))

    assert run([0, 1], [2, 0]).shape == (6, 2)
    with pytest.raises(Exception, match="system index is out of range"):
        run([0, 1], [3, 0])
    with pytest.raises(Exception, match="road index is out of range"):
        run([2, 1], [0, 0])
