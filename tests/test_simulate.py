import shutil

import numpy as np
import pytest
import scipy.signal

import jax.numpy as jnp
from qcm_jax import road as road_lib
from qcm_jax.simulate import (
    MAX_ROAD_SAMPLES,
    MIN_LANES,
    MIN_NATIVE_STEPS,
    Metrics,
    STATUS_NONFINITE,
    STATUS_OK,
    Scenario,
    _plan,
    _coef_program,
    _next_pow2,
    _stats_program,
    n_inputs,
    plant,
    simulate,
    simulate_lanes,
    step_bucket,
    trajectories,
)
from qcm_jax.vehicle import PAPER_VEHICLE, stiffness_damping

PAPER = Scenario()
DESIGNS = stiffness_damping(250.0, np.array([0.0, 1.0, 1.2, 2.5, 7.0]),
                            np.array([0.3, 0.12, 0.55, 0.2, 0.9]))


def _lsim_rms(scenario, k_s, b_s, seed, interp=True, settle=0):
    A, B, C, D = plant(scenario.vehicle, np.array(k_s), np.array(b_s), scenario.comfort, xp=np)
    h = np.asarray(road_lib.road_samples(scenario.road, [seed], scenario.speed, scenario.dt,
                                         dtype=jnp.float64))[0]
    if settle:  # lead-in: the end of the periodic road, then exactly one period
        h = np.concatenate([h[-1 - settle : -1], h[:-1]])
    t = np.arange(h.size) * scenario.dt
    _, y, _ = scipy.signal.lsim((A, B, C, D), h, t, interp=interp)
    y = y[settle:]
    f_static = scenario.vehicle.static_load
    return np.sqrt((y**2).mean(0)), np.abs(y[:, 1]).max(), (y[:, 1] < -f_static).mean()


@pytest.mark.parametrize("hold", ["foh", "zoh"])
def test_float64_equals_scipy_lsim(hold):
    scenario = PAPER._replace(hold=hold)
    k_s, b_s = DESIGNS
    got = simulate(scenario, k_s, b_s, [0, 4], dtype=jnp.float64)
    for j, seed in enumerate([0, 4]):
        for i in range(len(k_s)):
            rms, fmax, _ = _lsim_rms(scenario, k_s[i], b_s[i], seed, interp=hold == "foh")
            np.testing.assert_allclose(
                [got.acc_rms[j, i], got.fdyn_rms[j, i], got.travel_rms[j, i]], rms, rtol=1e-6
            )
            np.testing.assert_allclose(got.fdyn_max[j, i], fmax, rtol=1e-6)
    assert (np.asarray(got.status) == STATUS_OK).all()


def test_liftoff_on_rough_road_matches_lsim():
    scenario = PAPER._replace(road=road_lib.RoadSpec(k=5.5))  # K is data: PAPER's programs
    k_s, b_s = stiffness_damping(250.0, np.array([1.0, 3.0]), np.array([0.1, 0.1]))
    got = simulate(scenario, k_s, b_s, [2], dtype=jnp.float64)
    for i in range(2):
        _, _, lift = _lsim_rms(scenario, k_s[i], b_s[i], 2)
        assert lift > 0.01
        assert got.liftoff_fraction[0, i] == pytest.approx(lift, abs=1e-12)


def test_discard_transient_matches_lsim_tail():
    scenario = PAPER._replace(transient="discard", settle_time=1.5)
    k_s, b_s = DESIGNS
    got = simulate(scenario, k_s[1:3], b_s[1:3], [1], dtype=jnp.float64)
    for i in range(2):
        rms, _, _ = _lsim_rms(scenario, k_s[1 + i], b_s[1 + i], 1, settle=1500)
        np.testing.assert_allclose(got.acc_rms[0, i], rms[0], rtol=1e-6)


def test_float32_within_1e3_of_float64():
    fn = np.linspace(0.0, 10.0, 21)
    k_s, b_s = stiffness_damping(250.0, fn, 0.3)
    m32 = simulate(PAPER, k_s, b_s, [0, 1], dtype=jnp.float32)
    m64 = simulate(PAPER, k_s, b_s, [0, 1], dtype=jnp.float64)
    assert m32.acc_rms.dtype == jnp.float32
    for name in ("acc_rms", "fdyn_rms", "travel_rms", "fdyn_max"):
        a, b = np.asarray(getattr(m32, name), np.float64), np.asarray(getattr(m64, name))
        ok = b > 0
        np.testing.assert_allclose(a[ok], b[ok], rtol=1e-3, err_msg=name)


def test_time_domain_agrees_with_spectral_on_long_road():
    scenario = PAPER._replace(road=road_lib.RoadSpec(length=2000.0), transient="discard",
                              settle_time=5.0)
    k_s, b_s = DESIGNS
    k_s, b_s = k_s[1:], b_s[1:]
    t = simulate(scenario, k_s, b_s, [0], dtype=jnp.float64)
    s = simulate(scenario, k_s, b_s, [0], method="spectral", dtype=jnp.float64)
    for name in ("acc_rms", "fdyn_rms", "travel_rms"):
        np.testing.assert_allclose(getattr(t, name), getattr(s, name), rtol=0.01, err_msg=name)


def test_weighted_comfort_time_vs_spectral():
    scenario = PAPER._replace(road=road_lib.RoadSpec(length=2000.0), transient="discard",
                              settle_time=5.0, comfort="weighted")
    k_s, b_s = DESIGNS
    t = simulate(scenario, k_s[1:], b_s[1:], [0], dtype=jnp.float64)
    s = simulate(scenario, k_s[1:], b_s[1:], [0], method="spectral", dtype=jnp.float64)
    np.testing.assert_allclose(t.acc_rms, s.acc_rms, rtol=0.01)
    u = simulate(scenario._replace(comfort="unweighted"), k_s[1:], b_s[1:], [0],
                 dtype=jnp.float64)
    assert not np.allclose(t.acc_rms, u.acc_rms, rtol=0.05)  # the weighting does something
    np.testing.assert_allclose(t.fdyn_rms, u.fdyn_rms, rtol=1e-9)  # W_k leaves F_dyn alone


def test_weighted_time_domain_equals_lsim_of_augmented_system():
    scenario = PAPER._replace(comfort="weighted")
    k_s, b_s = DESIGNS
    got = simulate(scenario, k_s[2:3], b_s[2:3], [0], dtype=jnp.float64)
    rms, _, _ = _lsim_rms(scenario, k_s[2], b_s[2], 0)
    np.testing.assert_allclose(got.acc_rms[0, 0], rms[0], rtol=1e-6)


def test_batch_equals_one_at_a_time_exactly():
    k_s, b_s = DESIGNS
    seeds = [3, 0, 11]
    batch = simulate(PAPER, k_s, b_s, seeds)
    for j, seed in enumerate(seeds):
        for i in range(len(k_s)):
            one = simulate(PAPER, k_s[i : i + 1], b_s[i : i + 1], [seed])
            for name, field in one._asdict().items():
                np.testing.assert_array_equal(field[0, 0], getattr(batch, name)[j, i], err_msg=name)


def test_monte_carlo_chunks_equal_the_whole_run():
    # One design over many roads, cut into chunks of many roads each (they fill one host road
    # buffer in turn): every simulation as in one call without chunks, and as on its own.
    k_s, b_s = DESIGNS[0][:1], DESIGNS[1][:1]
    seeds = np.arange(70)
    whole = simulate(PAPER, k_s, b_s, seeds)
    chunked = simulate(PAPER, k_s, b_s, seeds, max_batch=32)  # 3 chunks of 32 lanes, 33 roads
    for a, b in zip(whole, chunked):
        np.testing.assert_array_equal(a, b)
    for seed in (0, 33, 69):  # the first, the second chunk's first and the last road
        alone = simulate(PAPER, k_s, b_s, [seed])
        for a, b in zip(alone, chunked):
            np.testing.assert_array_equal(np.asarray(a)[0], np.asarray(b)[seed])


def test_chunking_and_order_do_not_change_results():
    k_s, b_s = DESIGNS
    seeds = np.arange(5)
    whole = simulate(PAPER, k_s, b_s, seeds)
    chunked = simulate(PAPER, k_s, b_s, seeds, max_batch=3)
    for a, b in zip(whole, chunked):
        np.testing.assert_array_equal(a, b)
    perm = np.array([4, 2, 0, 3, 1])
    shuffled = simulate(PAPER, k_s[perm], b_s[perm], seeds[::-1])
    for a, b in zip(whole, shuffled):
        np.testing.assert_array_equal(np.asarray(a)[::-1][:, perm], b)


@pytest.mark.parametrize("n_designs, max_batch", [(1, None), (3, 7), (17, 33), (40, 100),
                                                  (40, 2048)])
def test_a_simulation_never_depends_on_its_batch(n_designs, max_batch):
    fn = np.linspace(0.3, 9.0, 40)
    k_s, b_s = stiffness_damping(250.0, fn, 0.35)
    ref = simulate(PAPER, k_s, b_s, [4, 1, 9])
    pick = np.random.default_rng(n_designs).choice(40, n_designs, replace=False)
    got = simulate(PAPER, k_s[pick], b_s[pick], [9, 4], max_batch=max_batch)
    for name in ("acc_rms", "fdyn_rms", "travel_rms", "fdyn_max"):
        np.testing.assert_array_equal(getattr(got, name), getattr(ref, name)[[2, 0]][:, pick])


@pytest.mark.parametrize("max_batch", [None, 32])
def test_per_chunk_coefficients_equal_the_shared_table(monkeypatch, max_batch):
    # Past MAX_SHARED_DESIGNS designs each chunk discretizes only its own designs (and its
    # lanes index that smaller table): the same numbers as the run's one shared table.
    import importlib

    driver = importlib.import_module("qcm_jax.simulate")
    k_s, b_s = DESIGNS
    seeds = [3, 0, 7]
    shared = simulate(PAPER, k_s, b_s, seeds, max_batch=max_batch)
    monkeypatch.setattr(driver, "MAX_SHARED_DESIGNS", 1)
    per_chunk = simulate(PAPER, k_s, b_s, seeds, max_batch=max_batch)
    for a, b in zip(shared, per_chunk):
        np.testing.assert_array_equal(a, b)


def test_second_call_does_not_recompile():
    k_s, b_s = DESIGNS
    simulate(PAPER, k_s, b_s, [0, 1])
    before = _compiled()
    simulate(PAPER, k_s * 1.1, b_s * 0.9, [5, 6])
    assert _compiled() == before


def _compiled():
    return _coef_program._cache_size(), _stats_program._cache_size()


def test_new_physics_compiles_no_new_kernel():
    # Masses, tyre, static load, road roughness, ISO class, time step and transient mode are
    # data: one kernel program serves them all (the step count is bucketed).
    sc = PAPER._replace(road=PAPER.road._replace(length=20.0))
    k_s, b_s = DESIGNS
    simulate(sc, k_s, b_s, [0, 1])
    before = _compiled()
    for change in ({"vehicle": PAPER_VEHICLE._replace(sprung_mass=260.0)},
                   {"vehicle": PAPER_VEHICLE._replace(tyre_stiffness=180e3, static_force=3e3)},
                   {"road": sc.road._replace(k=3.0)},
                   {"road": sc.road._replace(iso_class="C")},
                   {"transient": "discard", "settle_time": 0.002}):  # same step bucket
        simulate(sc._replace(**change), k_s, b_s, [0, 1])
    assert _compiled() == before
    a, b = (sc._replace(speed=v) for v in (30.0, 29.9))  # step counts 0.3 % apart
    assert step_bucket(n_inputs(a)) == step_bucket(n_inputs(b))
    simulate(a, k_s, b_s, [0, 1])
    simulate(b, k_s, b_s, [0, 1])
    assert _compiled() == before
    # Any number of designs: one coefficient program (blocks of lanes) per structure.
    simulate(sc, np.linspace(1e3, 4e4, 3000), np.full(3000, 900.0), [0, 1])
    assert _compiled()[0] == before[0]


@pytest.mark.skipif(not any(shutil.which(c) for c in ("c++", "g++", "clang++")),
                    reason="no C++ compiler for the native kernel")
def test_native_kernel_speeds_share_a_road_buffer():
    # The native kernel reads no sample past the count it is given: roads of up to
    # MIN_NATIVE_STEPS samples (the paper's 30 and 40 m/s) share one buffer length, so one
    # program; the numbers are those of the lax.scan kernel, whose buffer is each its own.
    sc = PAPER._replace(road=PAPER.road._replace(length=20.0))
    k_s, b_s = DESIGNS
    fast = sc._replace(speed=40.0)
    assert step_bucket(n_inputs(sc)) != step_bucket(n_inputs(fast))
    assert step_bucket(n_inputs(sc), "native") == step_bucket(n_inputs(fast), "native")
    assert step_bucket(MIN_NATIVE_STEPS + 1, "native") == step_bucket(MIN_NATIVE_STEPS + 1)
    simulate(sc, k_s, b_s, [0, 1], kernel="native")
    before = _compiled()
    got = simulate(fast, k_s, b_s, [0, 1], kernel="native")
    assert _compiled() == before
    want = simulate(fast, k_s, b_s, [0, 1], kernel="scan")
    for name in Metrics._fields:
        np.testing.assert_array_equal(getattr(got, name), getattr(want, name), err_msg=name)


def test_physical_parameters_are_data_not_constants():
    # The same numbers as a fresh scenario built with those values (no stale compiled
    # constant), and the parameter matters.
    k_s, b_s = DESIGNS
    sc = PAPER._replace(road=PAPER.road._replace(length=20.0))
    heavy = sc._replace(vehicle=PAPER_VEHICLE._replace(sprung_mass=400.0))
    base, alt = (simulate(s, k_s[1:], b_s[1:], [0, 1], dtype=jnp.float64) for s in (sc, heavy))
    assert not np.allclose(base.acc_rms, alt.acc_rms, rtol=1e-3)
    rms, _, _ = _lsim_rms(heavy, k_s[2], b_s[2], 1)
    np.testing.assert_allclose(alt.acc_rms[1, 1], rms[0], rtol=1e-6)


def test_no_suspension_means_no_body_motion():
    m = simulate(PAPER, [0.0], [0.0], [0], dtype=jnp.float64)
    assert float(m.acc_rms[0, 0]) == 0.0
    assert float(m.fdyn_rms[0, 0]) > 0.0


def test_nonfinite_is_reported_per_simulation():
    # Through the driver's programs (simulate's own, compiled already). batch_metrics, the
    # traceable twin, reports divergence per simulation in tests/test_native.py.
    k_s, b_s = DESIGNS
    roads = np.array(road_lib.road_samples(PAPER.road, [0, 1], PAPER.speed, PAPER.dt))
    roads[1, 100] = np.nan
    m = simulate_lanes(PAPER, k_s, b_s, roads)
    assert (np.asarray(m.status[0]) == STATUS_OK).all()
    assert (np.asarray(m.status[1]) == STATUS_NONFINITE).all()
    assert np.isfinite(m.acc_rms[0]).all() and np.isnan(m.acc_rms[1]).all()


def test_trajectories_match_rms():
    k_s, b_s = DESIGNS
    # One design on PAPER's road: the wheel-load command's run (tests/test_cli.py).
    t, h, y = trajectories(PAPER, k_s[1:2], b_s[1:2], [0], dtype=jnp.float64)
    m = simulate(PAPER, k_s[1:2], b_s[1:2], [0], dtype=jnp.float64)
    assert y.shape == (1, 1, t.size, 3) and h.shape == (1, t.size)
    np.testing.assert_allclose(np.sqrt((y[0, :, :, 0] ** 2).mean(-1)), m.acc_rms[0], rtol=1e-10)
    np.testing.assert_allclose(np.sqrt((y[0, :, :, 1] ** 2).mean(-1)), m.fdyn_rms[0], rtol=1e-10)


@pytest.mark.parametrize(
    "change, k_s, b_s, seeds, match",
    [
        ({}, [1000.0], [-1.0], [0], "b_s"),
        ({}, [np.nan], [100.0], [0], "k_s"),
        ({}, [1000.0], [100.0], [-1], "seed"),
        ({}, [1000.0], [100.0], [], "seeds"),
        ({"speed": -3.0}, [1000.0], [100.0], [0], "speed"),
        ({"dt": 0.0}, [1000.0], [100.0], [0], "dt"),
        ({"dt": 0.01}, [1000.0], [100.0], [0], "dt"),
        ({"hold": "cubic"}, [1000.0], [100.0], [0], "hold"),
        ({"transient": "skip"}, [1000.0], [100.0], [0], "transient"),
        ({"transient": "discard", "settle_time": -1.0}, [1000.0], [100.0], [0], "settle_time"),
        ({"vehicle": PAPER_VEHICLE._replace(sprung_mass=0.0)}, [1000.0], [100.0], [0],
         "sprung_mass"),
        # Not numbers at all: the field named, not numpy's "could not convert string to float"
        # (and a string of digits refused rather than read as a number).
        ({"vehicle": PAPER_VEHICLE._replace(sprung_mass="heavy")}, [1000.0], [100.0], [0],
         "sprung_mass = 'heavy': expected a real number"),
        ({"vehicle": PAPER_VEHICLE._replace(tyre_stiffness="200000")}, [1000.0], [100.0], [0],
         "tyre_stiffness = '200000'"),
        ({"speed": "fast"}, [1000.0], [100.0], [0], "speed = 'fast'"),
        ({"road": PAPER.road._replace(k=1j)}, [1000.0], [100.0], [0], "road_k = 1j"),
        ({}, ["a"], [100.0], [0], "k_s = \\['a'\\]"),
        ({}, [1000.0], None, [0], "b_s = None"),
    ],
)
def test_bad_inputs(change, k_s, b_s, seeds, match):
    with pytest.raises(ValueError, match=match):
        simulate(PAPER._replace(**change), k_s, b_s, seeds)


def test_wheel_hop_dt_check():
    # A very stiff tyre pushes wheel hop above the sampling Nyquist frequency.
    stiff = PAPER._replace(vehicle=PAPER_VEHICLE._replace(tyre_stiffness=1e9), dt=2e-3,
                           speed=10.0)
    with pytest.raises(ValueError, match="wheel hop"):
        simulate(stiff, [1000.0], [100.0], [0])


def test_float64_needs_x64(monkeypatch):
    from _jax_compat import enable_x64

    with enable_x64(False):
        with pytest.raises(ValueError, match="x64"):
            simulate(PAPER, [1000.0], [100.0], [0], dtype=np.float64)


@pytest.mark.parametrize("n_roads, n_designs", [(1, 1), (10, 10_000), (10, 1_000), (8, 4096),
                                                (1000, 1), (257, 3), (3, 48_000), (32, 1005),
                                                (10, 300), (2, 257), (4, 4097), (100_000, 1)])
@pytest.mark.parametrize("per_device", [16, 32])
def test_chunks_are_whole_lanes_with_little_padding(n_roads, n_designs, per_device):
    max_batch = 4096 * per_device // 16
    n_samples = 8448
    plan = _plan(n_roads, n_designs, max_batch, per_device, n_samples)
    total = n_roads * n_designs
    assert plan.lanes % per_device == 0 and plan.lanes <= max(max_batch, per_device)
    assert plan.chunks * plan.lanes >= total > (plan.chunks - 1) * plan.lanes
    # A chunk's roads fit its table, and the table fits the road memory cap.
    assert plan.rows >= min(n_roads, (plan.lanes - 1) // n_designs + 2)
    assert plan.rows * n_samples <= max(2 * n_samples, MAX_ROAD_SAMPLES)
    # Padding: whole vectors, the MIN_LANES floor, then at most an octave on one chunk;
    # equal chunks (a vector of padding each) when the grid needs several.
    least = -(-total // per_device) * per_device
    padded = plan.chunks * plan.lanes
    if plan.chunks == 1:
        assert padded <= max(min(MIN_LANES, max_batch), 2 * least)
        # Few shapes: a power of two (or the cap).
        road_capped = (plan.rows + 1) * n_samples > MAX_ROAD_SAMPLES
        assert plan.lanes == _next_pow2(plan.lanes) or plan.lanes == max_batch or road_capped
    else:
        assert padded <= total + plan.chunks * per_device
