import numpy as np
import pytest

import jax
import jax.numpy as jnp
from qcm_jax import road
from qcm_jax.road import RoadSpec


def test_fft_synthesis_equals_direct_sum():
    spec = RoadSpec(k=2.0, length=250.0)
    n_samples, length = road.road_grid(spec, 30.0, 1e-3)
    amps = jnp.asarray(road.harmonic_amplitudes(spec, length))
    phases = road.road_phases(jax.random.PRNGKey(road.ROAD_STREAM), [0, 7], amps.shape[0])
    h = road.synthesize(amps, phases.astype(jnp.float64), n_samples)
    x = np.arange(n_samples) * length / n_samples
    ref = road.direct_sum(amps, phases, x, length)
    np.testing.assert_allclose(h, ref, rtol=0, atol=1e-12 * np.abs(ref).max())


def test_samples_are_eq15_at_x_equals_vt():
    spec = RoadSpec(k=3.0, length=100.0)
    v, dt = 25.0, 2e-3
    h = road.road_samples(spec, [3], v, dt, dtype=jnp.float64)[0]
    n_samples, length = road.road_grid(spec, v, dt)
    assert h.shape == (n_samples + 1,)
    assert abs(length - 100.0) <= v * dt / 2
    t = np.arange(h.shape[0]) * dt
    amps = jnp.asarray(road.harmonic_amplitudes(spec, length))
    phases = road.road_phases(jax.random.PRNGKey(road.ROAD_STREAM), [3], amps.shape[0])[0]
    np.testing.assert_allclose(h, road.direct_sum(amps, phases, v * t, length), atol=1e-12)


@pytest.mark.parametrize("n_settle", [None, 120, 1300])
def test_road_inputs_are_eq15_along_the_drive(n_settle):
    # The simulation driver's buffer, made on the device: the lead-in wraps round the period
    # (1,300 samples > M = 500), then one period (or, without a lead-in, the closed road), then
    # zeros; every height against eq. 15 term by term at the position the car is at.
    spec = RoadSpec(k=3.0, length=20.0)
    v, dt, pad = 20.0, 2e-3, 37
    n_samples, length = road.road_grid(spec, v, dt)
    seeds = [4, 11, 2]
    n_in = n_samples + 1 if n_settle is None else n_settle + n_samples
    got = np.asarray(road.road_inputs(spec, seeds, v, dt, n_settle=n_settle, length=n_in + pad,
                                      dtype=jnp.float64))
    assert got.shape == (3, n_in + pad)
    m = np.arange(n_in) if n_settle is None else (np.arange(n_in) - n_settle) % n_samples
    amps = road.harmonic_amplitudes(spec, length)
    phases = road.road_phases(jax.random.PRNGKey(road.ROAD_STREAM), seeds, amps.shape[0])
    ref = road.direct_sum(amps, phases, m * length / n_samples, length)
    np.testing.assert_allclose(got[:, :n_in], ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    assert not got[:, n_in:].any()
    # and the same numbers as the public road samples, driven (float32: the same bits)
    rows = road.road_samples(spec, seeds, v, dt)
    np.testing.assert_array_equal(
        road.road_inputs(spec, seeds, v, dt, n_settle=n_settle, length=n_in)[:, :n_in],
        road.drive_rows(rows, n_settle))


def test_road_layouts_of_one_length_share_a_program():
    # The lead-in is data (a gather index): another settle time, or a closed period padded to
    # the same length, compiles nothing; a buffer too short for the drive is refused.
    spec = RoadSpec(k=3.0, length=20.0)
    road.road_inputs(spec, [1, 2], 20.0, 2e-3, n_settle=50, length=900)
    before = road._programs_held()
    for n_settle in (None, 0, 333):
        road.road_inputs(spec, [1, 2], 20.0, 2e-3, n_settle=n_settle, length=900)
    assert road._programs_held() == before
    with pytest.raises(ValueError, match="length = 600"):
        road.road_inputs(spec, [1], 20.0, 2e-3, n_settle=333, length=600)


@pytest.mark.parametrize("make_key", [jax.random.PRNGKey, jax.random.key])
def test_phases_are_jax_default_generators_uniforms(make_key):
    # The phases are drawn through the unrolled Threefry (qcm_jax.threefry); the reference is
    # JAX's own generator, seed by seed, raw and typed keys alike.
    key, seeds = make_key(road.ROAD_STREAM), [0, 1, 9, 2**32 - 1]
    got = road.road_phases(key, seeds, 37)
    for row, seed in zip(np.asarray(got), seeds):
        u = jax.random.uniform(jax.random.fold_in(key, seed), (37,), jnp.float32)
        np.testing.assert_array_equal(row, np.asarray((2.0 * np.pi) * u))
    other = jax.random.key(road.ROAD_STREAM, impl="rbg")  # another generator: drawn as is
    want = jax.random.uniform(jax.random.fold_in(other, 9), (37,), jnp.float32) * (2 * np.pi)
    np.testing.assert_array_equal(road.road_phases(other, [9], 37)[0], want)


def test_paper_grid_has_8334_samples():
    n_samples, length = road.road_grid(RoadSpec(), 30.0, 1e-3)
    assert n_samples + 1 == 8334
    assert length == pytest.approx(249.99)


def test_road_is_its_own_seed_only():
    spec = RoadSpec()
    both = road.road_samples(spec, [5, 9], 30.0, 1e-3)
    alone = road.road_samples(spec, [9], 30.0, 1e-3)
    np.testing.assert_array_equal(both[1], alone[0])
    assert not np.allclose(both[0], both[1])


def test_float32_and_float64_share_the_road():
    spec = RoadSpec()
    h32 = road.road_samples(spec, [1], 30.0, 1e-3, dtype=jnp.float32)
    h64 = road.road_samples(spec, [1], 30.0, 1e-3, dtype=jnp.float64)
    scale = float(jnp.abs(h64).max())
    assert float(jnp.abs(h32 - h64).max()) < 1e-5 * scale


@pytest.mark.parametrize("k", [2.0, 3.0, 4.5])
def test_periodogram_follows_class_line(k):
    # One-sided periodogram of the spatial samples, averaged over seeds and over octave-wide
    # bands, must sit on G_d(n) = 2^(2K−1)·1e-6 (n0/n)² (and the phases must not matter).
    spec = RoadSpec(k=k, length=250.0)
    v, dt = 10.0, 5e-3  # 0.05 m spacing
    h = np.asarray(road.road_samples(spec, np.arange(8), v, dt, dtype=jnp.float64))[:, :-1]
    n_samples, length = road.road_grid(spec, v, dt)
    dx = length / n_samples
    X = np.fft.rfft(h, axis=-1)
    psd = 2 * np.abs(X) ** 2 * dx / n_samples  # one-sided, m³
    n = np.fft.rfftfreq(n_samples, dx)
    expected = road.psd_at_n0(k) * (spec.n0 / np.where(n > 0, n, np.inf)) ** 2
    band = (n >= 0.01) & (n <= 4.0)
    np.testing.assert_allclose(psd[:, band].mean(0), expected[band], rtol=1e-8)
    assert np.all(psd[:, n > 4.0 + 1e-9] < 1e-20)


def test_iso_classes_and_k():
    lo, mean, hi = road.iso_class_psd("A")
    assert (lo, mean, hi) == pytest.approx((8e-6, 16e-6, 32e-6))
    assert road.iso_class_psd("b")[1] == pytest.approx(64e-6)
    assert road.iso_class_psd("H")[2] == pytest.approx(16e-6 * 4**7 * 2)
    assert road.k_from_psd(32e-6) == pytest.approx(3.0)  # K = 3 is the A/B boundary
    assert road.psd_at_n0(2.0) == pytest.approx(8e-6)  # the paper's K = 2 lies inside A
    assert road.road_k(RoadSpec(k=2.0, iso_class="B")) == pytest.approx(3.5)
    with pytest.raises(ValueError, match="iso_class"):
        road.iso_class_psd("Z")


@pytest.mark.parametrize(
    "kwargs, speed, dt, match",
    [
        ({"length": 0.0}, 30.0, 1e-3, "length"),
        ({"length": -5.0}, 30.0, 1e-3, "length"),
        ({}, 0.0, 1e-3, "speed"),
        ({}, float("nan"), 1e-3, "speed"),
        ({}, 30.0, -1e-3, "dt"),
        ({"k": float("inf")}, 30.0, 1e-3, "road_k"),
        ({"iso_class": "Q"}, 30.0, 1e-3, "iso_class"),
    ],
)
def test_bad_road(kwargs, speed, dt, match):
    with pytest.raises(ValueError, match=match):
        road.validate_road(RoadSpec(**kwargs), speed, dt)


def test_dt_too_coarse_names_the_largest_dt():
    with pytest.raises(ValueError, match=r"dt = 0.005 s.*use dt < 0.00416667"):
        road.validate_road(RoadSpec(), 30.0, 5e-3)


# --- ISO 8608 waviness ------------------------------------------------------------------------


def test_waviness_two_is_eq15_bit_for_bit():
    # w = 2 takes eq. 15's own arithmetic (no power), so every result made before the
    # waviness existed is unchanged.
    spec = RoadSpec(k=2.5, n0=0.1, waviness=2.0)
    _, length = road.road_grid(spec, 30.0, 1e-3)
    dn = 1.0 / length
    n_i = np.arange(1, road.harmonic_count(spec) + 1, dtype=np.float64) * dn
    eq15 = np.sqrt(dn) * 2.0**2.5 * 1e-3 * 0.1 / n_i
    np.testing.assert_array_equal(road.harmonic_amplitudes(spec, length), eq15)
    np.testing.assert_array_equal(road.road_samples(spec, [3], 30.0, 1e-3),
                                  road.road_samples(RoadSpec(k=2.5), [3], 30.0, 1e-3))


@pytest.mark.parametrize("w", [1.5, 3.0])
def test_periodogram_follows_the_iso8608_line_of_any_waviness(w):
    spec = RoadSpec(k=3.0, length=200.0, waviness=w)
    v, dt = 10.0, 5e-3
    h = np.asarray(road.road_samples(spec, [0, 1], v, dt, dtype=jnp.float64))[:, :-1]
    n_samples, length = road.road_grid(spec, v, dt)
    dx = length / n_samples
    psd = (2 * np.abs(np.fft.rfft(h, axis=-1)) ** 2 * dx / n_samples).mean(0)
    n = np.fft.rfftfreq(n_samples, dx)
    band = (n > 0) & (n <= 4.0)
    expected = 2.0 ** (2 * 3.0 - 1) * 1e-6 * (n[band] / 0.1) ** -w  # G_d(n0)(n/n0)^-w
    np.testing.assert_allclose(psd[band], expected, rtol=1e-8)


def test_spectral_method_takes_the_waviness():
    # RMS travel from the transfer function and ISO 8608's PSD: √(Σ |H(jω_i)|² G_d(n_i) Δn).
    from qcm_jax.simulate import Scenario, simulate
    from qcm_jax.vehicle import Vehicle, stiffness_damping, transfer_functions

    sc = Scenario(road=RoadSpec(k=3.0, waviness=2.6))
    k_s, b_s = stiffness_damping(250.0, np.array([1.4]), np.array([0.35]))
    m = simulate(sc, k_s, b_s, [0], method="spectral", dtype=jnp.float64)
    _, length = road.road_grid(sc.road, sc.speed, sc.dt)
    n = np.arange(1, road.harmonic_count(sc.road) + 1) / length
    gd = 2.0**5 * 1e-6 * (n / 0.1) ** -2.6
    _, _, h_travel = transfer_functions(Vehicle(), k_s[0], b_s[0], 2j * np.pi * n * sc.speed)
    expected = np.sqrt(np.sum(np.abs(h_travel) ** 2 * gd / length))
    assert m.travel_rms[0, 0] == pytest.approx(expected, rel=1e-10)


def test_waviness_is_data_traced_and_compiles_nothing_new():
    def rms(w):
        h = road.road_samples(RoadSpec(k=2.0, waviness=w), [1], 30.0, 1e-3, dtype=jnp.float64)
        return jnp.sqrt(jnp.mean(h**2))

    grad = jax.grad(rms)(2.4)
    step = 1e-5
    central = (rms(2.4 + step) - rms(2.4 - step)) / (2 * step)
    assert float(grad) == pytest.approx(float(central), rel=1e-6)
    road.road_samples(RoadSpec(waviness=2.2), [0], 30.0, 1e-3)
    before = road._programs_held()
    road.road_samples(RoadSpec(waviness=1.9), [0], 30.0, 1e-3)
    assert road._programs_held() == before


def test_bad_waviness_is_named():
    with pytest.raises(ValueError, match="waviness = 11"):
        road.validate_road(RoadSpec(waviness=11.0), 30.0, 1e-3)
