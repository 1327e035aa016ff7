"""Road descriptors against independent references: the IRI against a golden car simulated
by scipy's lsim (elevation input, its own moving average and start) and against the golden
car's frequency response on a sinusoid; the ISO 8608 waviness against a plain numpy FFT fit;
the class letters against the standard's bounds."""

import json

import numpy as np
import pytest

from qcm_jax import descriptors, road
from qcm_jax.cli import main
from qcm_jax.road import RoadSpec

V_IRI = 80 / 3.6
C, K1, K2, MU = 6.0, 653.0, 63.3, 0.15  # ASTM E1926's golden car, per unit sprung mass


def golden_car_elevation():
    """(A, B, C, D) with the road elevation as input and ż_s − ż_u as output."""
    a = np.array([[0, 1, 0, 0], [-K2, -C, K2, C], [0, 0, 0, 1],
                  [K2 / MU, C / MU, -(K1 + K2) / MU, -C / MU]], float)
    return a, np.array([[0], [0], [0], [K1 / MU]]), np.array([[0, 1, 0, -1.0]]), [[0.0]]


def iri_by_lsim(h, dx):
    """IRI = (1/L)∫|ż_s − ż_u| dt over the 250 mm moving average of the profile, the car
    starting on the mean slope of the first 11 m (scipy's lsim, linear between samples)."""
    from scipy import signal

    base = max(1, round(0.25 / dx))
    smooth = np.convolve(h, np.ones(base) / base, mode="valid")
    t = np.arange(smooth.size) * dx / V_IRI
    i11 = round(11 / dx)
    slope = (h[i11] - h[0]) / (i11 * dx)
    x0 = [smooth[0], V_IRI * slope, smooth[0], V_IRI * slope]
    _, y, _ = signal.lsim(golden_car_elevation(), smooth, t, X0=x0, interp=True)
    return 1000 * np.mean(np.abs(y[1:])) / V_IRI


@pytest.mark.parametrize("k", [2.0, 4.0])
def test_iri_equals_an_independent_golden_car(k):
    h = np.asarray(road.road_samples(RoadSpec(k=k, length=300.0), [4], 25.0, 1e-3,
                                     dtype=np.float64))[0]
    got = descriptors.iri(h, 0.025)
    ref = iri_by_lsim(h, 0.025)
    # Acceptance: 3 %. The two are the same mathematics (a slope held over each interval is
    # an elevation linear between samples), so they agree to rounding (measured: 4e-16).
    assert got == pytest.approx(ref, rel=1e-9)


def test_iri_of_a_sinusoid_from_the_frequency_response():
    # h = a sin(2πx/λ): in steady state |ż_s − ż_u|/V has amplitude a·g·(2π/λ)·|H(jω)|,
    # H = (Z_s − Z_u)/Y, ω = 2πV/λ, g the moving average's gain; its mean is 2/π of that.
    a, wavelength, dx = 0.004, 6.0, 0.05
    x = np.arange(0, 3000.0 + dx / 2, dx)
    h = a * np.sin(2 * np.pi * x / wavelength)
    omega = 2 * np.pi * V_IRI / wavelength
    A, B, _, _ = golden_car_elevation()
    rel = np.array([1.0, 0, -1.0, 0]) @ np.linalg.solve(1j * omega * np.eye(4) - A, B[:, 0])
    base = round(0.25 / dx)
    gain = abs(np.sin(np.pi * base * dx / wavelength) / (base * np.sin(np.pi * dx / wavelength)))
    expected = 1000 * (2 / np.pi) * a * gain * (2 * np.pi / wavelength) * abs(rel)
    assert descriptors.iri(h, dx) == pytest.approx(expected, rel=0.01)


def numpy_fit(h, dx, lo, hi):
    """The independent spectral computation: periodogram by numpy's FFT and a straight line
    through log G vs log n over the band's bins."""
    g = 2 * np.abs(np.fft.rfft(h)) ** 2 * dx / h.size
    n = np.fft.rfftfreq(h.size, dx)
    band = (n >= lo) & (n <= hi)
    slope, intercept = np.polyfit(np.log10(n[band] / 0.1), np.log10(g[band]), 1)
    return -slope, 10**intercept


@pytest.mark.parametrize("w", [1.6, 2.0, 2.8])
def test_waviness_of_a_long_road_within_1_percent(w):
    # A 4 km road with a known waviness, made here (numpy's own random phases and irfft).
    dx, n_pts = 0.1, 40_000
    n = np.fft.rfftfreq(n_pts, dx)
    gd0 = 16e-6 * 4.0**3  # class D's geometric mean
    rng = np.random.default_rng(int(w * 10))
    amp = np.zeros_like(n)
    amp[1:] = np.sqrt(2 * gd0 * (n[1:] / 0.1) ** -w * (n[1] - n[0]))
    spectrum = 0.5 * n_pts * amp * np.exp(2j * np.pi * rng.uniform(size=n.size))
    h = np.fft.irfft(spectrum, n_pts)
    ref_w, ref_gd = numpy_fit(h, dx, 0.011, 2.5)
    assert ref_w == pytest.approx(w, rel=1e-9)  # deterministic amplitudes: exact
    closed = np.append(h, h[:1])  # as road_samples gives it: the period closed
    got = descriptors.describe(closed, dx, periodic=True)
    assert got.waviness == pytest.approx(ref_w, rel=1e-6)
    assert got.gd_n0_m3 == pytest.approx(ref_gd, rel=1e-6)
    assert got.iso_class == "D"
    # The same road as a measured one (not known to be periodic: detrended, Hann window):
    # within 1 % of the numpy fit (measured: 0.08-0.4 %). Half of it, which really is not
    # periodic, has half the bins and twice the variance: within 2 % (measured: 0.2-0.9 %).
    assert descriptors.describe(h, dx, periodic=False).waviness == pytest.approx(ref_w, rel=0.01)
    part = h[: n_pts // 2]
    assert descriptors.describe(part, dx, periodic=False).waviness == pytest.approx(
        ref_w, rel=0.02)


@pytest.mark.parametrize("k, w", [(2.0, 2.0), (3.6, 1.7), (1.0, 3.0)])
def test_eq15_road_descriptors_are_its_own_parameters(k, w):
    spec = RoadSpec(k=k, waviness=w)
    h = np.asarray(road.road_samples(spec, [2], 30.0, 1e-3, dtype=np.float64))[0]
    d = descriptors.describe(h, 0.03, periodic=True, n_max=spec.n_max)
    assert d.waviness == pytest.approx(w, rel=1e-6)
    assert d.gd_n0_m3 == pytest.approx(2.0 ** (2 * k - 1) * 1e-6, rel=1e-6)
    upper = 32e-6 * 4.0 ** np.arange(8)  # ISO 8608: A < 32e-6 m³, each letter 4× rougher
    assert d.iso_class == "ABCDEFGH"[int(np.searchsorted(upper, d.gd_n0_m3))]


@pytest.mark.parametrize("gd, letter", [(1e-6, "A"), (31.9e-6, "A"), (32.1e-6, "B"),
                                        (127e-6, "B"), (129e-6, "C"), (8191e-6, "E"),
                                        (8193e-6, "F"), (131071e-6, "G"), (131073e-6, "H"),
                                        (1.0, "H")])
def test_class_letters_follow_the_standards_bounds(gd, letter):
    assert descriptors.iso_class_of(gd) == letter


def test_too_short_a_road_has_no_fit_but_still_an_answer():
    d = descriptors.describe(np.zeros(40), 0.5, periodic=False)
    assert np.isnan(d.gd_n0_m3) and d.iso_class is None
    assert d.as_dict()["gd_n0_m3"] is None


def test_road_command_prints_and_emits_descriptors(tmp_path, capsys):
    assert main(["road", "--iso-class", "C", "--waviness", "2.5", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    (row,) = doc["roads"]
    assert set(row) >= {"road", "k", "seed", "iri_m_per_km", "gd_n0_m3", "waviness",
                        "iso_class", "rms_height_m", "length_m", "band"}
    assert row["iso_class"] == "C" and row["waviness"] == pytest.approx(2.5, rel=1e-6)
    path = tmp_path / "r.csv"
    path.write_text("x,h\n" + "".join(f"{0.2 * i:.1f},{0.003 * np.sin(i / 7):.6f}\n"
                                     for i in range(2000)))
    assert main(["road", "--road-file", str(path)]) == 0
    out = capsys.readouterr().out
    assert out.startswith(str(path)) and "IRI" in out and "m/km" in out and "class" in out
