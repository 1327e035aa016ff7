"""Road descriptors: the IRI (ASTM E1926) and the fitted ISO 8608 roughness, waviness and class.

**IRI** (International Roughness Index, m/km). ASTM E1926 drives the *golden quarter car*
(per unit sprung mass: c = c_s/m_s = 6.0 s⁻¹, k1 = k_t/m_s = 653 s⁻², k2 = k_s/m_s = 63.3 s⁻²,
μ = m_u/m_s = 0.15) at 80 km/h over the profile smoothed by a 250 mm moving average, and
averages the rectified suspension slope |ż_s − ż_u|/V over the length. It is computed as the
standard does: the input is the slope of the smoothed profile, (y_{i+b} − y_i)/(b·dx) with
b = max(1, round(0.25 m/dx)) (the slope of a 250 mm moving average), held over each interval
(the exact discrete solution, ST = e^{A dx/V}, PR = A⁻¹(ST − I)B); the state starts on the
mean slope of the first 11 m (z_s' = z_u' = that slope, velocities 0), and the IRI is the mean
of |z_s' − z_u'| times 1000.

**ISO 8608** roughness G_d(n0) (m³, n0 = 0.1 cycles/m) and waviness w of
G_d(n) = G_d(n0)·(n/n0)^−w: the one-sided displacement PSD of the profile (a periodogram over
one period for a periodic synthetic road; linear trend removed and a Hann window otherwise),
averaged in one-third-octave bands (ISO 8608's smoothing), then a least-squares fit of
log G against log n over the ISO band 0.011 … 2.83 cycles/m (clipped to what the profile
resolves). The model is averaged over each band's own frequencies exactly as the data are, so a
pure power law is recovered exactly whatever the binning. The class letter is the ISO 8608
class whose G_d(n0) range holds the fit (A < 32·10⁻⁶ m³, each later letter 4× rougher).

Pure numpy, float64: descriptors are reported, never differentiated.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from qcm_jax.errors import InputError
from qcm_jax.road import iso_class_psd
from qcm_jax.types import ISO_CLASSES

__all__ = ["GOLDEN_CAR", "IRI_SPEED", "IRI_BASE_LENGTH", "ISO_BAND", "ISO_N0",
           "golden_car", "iri", "road_psd", "band_average", "fit_iso8608", "iso_class_of",
           "RoadDescriptors", "describe", "RoadSet", "road_sets"]

GOLDEN_CAR = {"c": 6.0, "k1": 653.0, "k2": 63.3, "mu": 0.15}  # ASTM E1926, per unit m_s
IRI_SPEED = 80.0 / 3.6  # m/s
IRI_BASE_LENGTH = 0.25  # m, the moving average
IRI_INIT_LENGTH = 11.0  # m, the initial slope
ISO_BAND = (0.011, 2.83)  # cycles/m, ISO 8608's classification range
ISO_N0 = 0.1  # cycles/m


def golden_car() -> tuple[np.ndarray, np.ndarray]:
    """(A (4, 4), B (4,)) of the golden car, state [z_s, ż_s, z_u, ż_u], input the road."""
    c, k1, k2, mu = (GOLDEN_CAR[n] for n in ("c", "k1", "k2", "mu"))
    a = np.array([[0.0, 1.0, 0.0, 0.0],
                  [-k2, -c, k2, c],
                  [0.0, 0.0, 0.0, 1.0],
                  [k2 / mu, c / mu, -(k1 + k2) / mu, -c / mu]])
    return a, np.array([0.0, 0.0, 0.0, k1 / mu])


def _zoh(a: np.ndarray, b: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretization (A is diagonalizable with distinct eigenvalues)."""
    lam, vec = np.linalg.eig(a)
    st = (vec * np.exp(lam * dt)) @ np.linalg.inv(vec)
    st = st.real
    return st, np.linalg.solve(a, (st - np.eye(a.shape[0])) @ b)


def iri(h, dx: float) -> float:
    """IRI in m/km of heights ``h`` ``(P,)`` (m) sampled every ``dx`` m (ASTM E1926).

    Raises:
        InputError: fewer samples than the 250 mm moving average spans, or a bad ``dx``.
    """
    h = np.asarray(h, np.float64).reshape(-1)
    dx = float(dx)
    if not (math.isfinite(dx) and dx > 0):
        raise InputError(f"dx = {dx}: the sample spacing must be a finite number > 0 m")
    base = max(1, int(round(IRI_BASE_LENGTH / dx)))
    if h.size < base + 2:
        raise InputError(f"IRI: {h.size} samples at {dx:g} m are too few (the 250 mm moving "
                         "average needs more)")
    st, pr = _zoh(*golden_car(), dx / IRI_SPEED)
    slope = (h[base:] - h[:-base]) / (base * dx)  # the smoothed profile's slope per interval
    i11 = min(h.size - 1, max(1, int(round(IRI_INIT_LENGTH / dx))))
    s0 = (h[i11] - h[0]) / (i11 * dx)
    rectified = _rectified_slope(st, pr, np.array([s0, 0.0, s0, 0.0]), slope)
    return float(rectified.mean() * 1000.0)


def _rectified_slope(st, pr, x0, u) -> np.ndarray:
    """|z_s' − z_u'| after each step of x_{k+1} = ST x_k + PR u_k, ``(len(u),)``.

    Blocks of 256 steps: within a block x_{k0+j} = ST^j x_{k0} + Σ_{i<j} ST^{j−1−i} PR u_{k0+i},
    a matrix product with precomputed powers (the impulse response), so the loop runs per
    block, not per sample.
    """
    block = 256
    powers = np.empty((block + 1, 4, 4))
    powers[0] = np.eye(4)
    for j in range(1, block + 1):
        powers[j] = st @ powers[j - 1]
    out_row = np.array([1.0, 0.0, -1.0, 0.0])
    c_free = np.einsum("i,jik->jk", out_row, powers[1:])  # (block, 4): row·ST^(j+1)
    impulse = np.array([out_row @ powers[j] @ pr for j in range(block)])  # row·ST^j·PR
    # toeplitz[j, i] = impulse[j − i] for i ≤ j: the forced response within a block
    j_idx, i_idx = np.meshgrid(np.arange(block), np.arange(block), indexing="ij")
    toeplitz = np.where(i_idx <= j_idx, impulse[np.clip(j_idx - i_idx, 0, None)], 0.0)
    out = np.empty(u.size)
    x = np.asarray(x0, np.float64)
    for k0 in range(0, u.size, block):
        ub = u[k0 : k0 + block]
        m = ub.size
        out[k0 : k0 + m] = c_free[:m] @ x + toeplitz[:m, :m] @ ub
        # the state after the block
        x = powers[m] @ x + np.einsum("ijk,k,i->j", powers[m - 1 :: -1][:m], pr, ub)
    return np.abs(out)


def road_psd(h, dx: float, *, periodic: bool) -> tuple[np.ndarray, np.ndarray]:
    """One-sided displacement PSD of a profile: ``(n (cycles/m), G_d (m³))`` for n > 0.

    Args:
        h: ``(P,)`` heights, m, every ``dx`` m. A periodic road (eq. 15 over one period) is
            given without its closing sample: its periodogram is exact (no window).
        periodic: ``False`` for a measured road: the linear trend is removed and a Hann window
            applied (power-corrected), so the ends' mismatch does not leak over the spectrum.
    """
    h = np.asarray(h, np.float64).reshape(-1)
    n_pts = h.size
    if periodic:
        y, norm = h - h.mean(), float(n_pts)
    else:
        t = np.arange(n_pts)
        y = h - np.polyval(np.polyfit(t, h, 1), t)
        window = np.hanning(n_pts)
        y, norm = y * window, float(np.sum(window**2))
    psd = 2.0 * np.abs(np.fft.rfft(y)) ** 2 * dx / norm
    n = np.fft.rfftfreq(n_pts, dx)
    return n[1:], psd[1:]


def band_average(n, g, lo: float, hi: float, *, per_octave: int = 3):
    """PSD values averaged in 1/``per_octave``-octave bands (centres n0·2^(j/per_octave)) that
    lie inside [lo, hi]: ``(bands, means)``, ``bands`` a list of index arrays into ``n``."""
    n, g = np.asarray(n), np.asarray(g)
    half = 2.0 ** (0.5 / per_octave)
    j_lo = math.ceil(per_octave * math.log2(lo * half / ISO_N0))
    j_hi = math.floor(per_octave * math.log2(hi / half / ISO_N0))
    bands, means = [], []
    for j in range(j_lo, j_hi + 1):
        centre = ISO_N0 * 2.0 ** (j / per_octave)
        idx = np.flatnonzero((n >= centre / half) & (n < centre * half))
        if idx.size:
            bands.append(idx)
            means.append(float(g[idx].mean()))
    return bands, np.array(means)


def fit_iso8608(n, g, *, band=ISO_BAND) -> tuple[float, float]:
    """(G_d(n0) m³, w): least squares of log band-mean PSD against the band-averaged model
    G_d(n0)·(n/n0)^−w over ``band`` (cycles/m; n0 = 0.1), each band weighted by its number
    of periodogram bins (the inverse of its mean's relative variance).

    For each w the best log G_d(n0) is the weighted mean residual; w minimizes the weighted
    sum of squares (golden-section search on [0, 10]).

    Raises:
        InputError: fewer than 3 bands with power inside ``band``.
    """
    n, g = np.asarray(n, np.float64), np.asarray(g, np.float64)
    bands, means = band_average(n, g, *band)
    keep = [i for i, m in enumerate(means) if m > 0]
    if len(keep) < 3:
        raise InputError(f"ISO 8608 fit: {len(keep)} one-third-octave band(s) with power "
                         f"between {band[0]:.3g} and {band[1]:.3g} cycles/m; the road is too "
                         "short or too coarse to fit (need 3)")
    bands = [bands[i] for i in keep]
    log_data = np.log(means[keep])
    log_n = [np.log(n[b] / ISO_N0) for b in bands]

    # A band mean of m periodogram bins has a relative variance ∝ 1/m: weighted least squares
    # (a pure power law is fitted exactly whatever the weights).
    weight = np.array([b.size for b in bands], np.float64)
    weight /= weight.sum()

    def residuals(w):
        model = np.array([np.log(np.mean(np.exp(-w * ln))) for ln in log_n])
        r = log_data - model
        offset = float(np.sum(weight * r))
        return r - offset, offset

    def sse(w):
        return float(np.sum(weight * residuals(w)[0] ** 2))

    a, b = 0.0, 10.0
    phi = (math.sqrt(5.0) - 1.0) / 2.0
    c, d = b - phi * (b - a), a + phi * (b - a)
    fc, fd = sse(c), sse(d)
    while b - a > 1e-10:
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - phi * (b - a)
            fc = sse(c)
        else:
            a, c, fc = c, d, fd
            d = a + phi * (b - a)
            fd = sse(d)
    w = 0.5 * (a + b)
    return float(math.exp(residuals(w)[1])), float(w)


def iso_class_of(gd_n0: float) -> str:
    """The ISO 8608 class letter A–H whose G_d(n0) range holds ``gd_n0`` (m³); past H's upper
    bound still H (the standard's last class)."""
    for letter in ISO_CLASSES:
        if gd_n0 < iso_class_psd(letter)[2]:
            return letter
    return ISO_CLASSES[-1]


class RoadDescriptors(NamedTuple):
    """What a suspension engineer reads off a road.

    Attributes:
        iri_m_per_km: IRI, m/km (ASTM E1926).
        gd_n0_m3: fitted ISO 8608 G_d(n0), m³ (n0 = 0.1 cycles/m).
        waviness: fitted ISO 8608 w.
        iso_class: the letter of ``gd_n0_m3``.
        (A value that cannot be computed on a road too short for it is NaN, the class None.)
        rms_height_m: RMS of the heights about their mean, m.
        length_m: the length described, m.
        band: (lo, hi) cycles/m of the fit.
    """

    iri_m_per_km: float
    gd_n0_m3: float
    waviness: float
    iso_class: str
    rms_height_m: float
    length_m: float
    band: tuple

    def as_dict(self) -> dict:
        """Plain JSON values: a NaN (not computable on this road) becomes ``None``."""
        def plain(v):
            return None if isinstance(v, float) and not math.isfinite(v) else v

        d = {k: plain(v) for k, v in self._asdict().items()}
        d["band"] = [plain(v) for v in self.band]
        return d


def describe(h, dx: float, *, periodic: bool, n_max: float | None = None) -> RoadDescriptors:
    """Descriptors of the road samples ``h`` ``(P,)`` (m) every ``dx`` m, as a car drives them
    (:func:`qcm_jax.road.road_samples`' rows).

    Args:
        periodic: an eq. 15 road over one period whose last sample closes it (its PSD is the
            exact periodogram of the first P − 1) — else a measured road (detrended, Hann
            window).
        n_max: the road's highest spatial frequency where it is band-limited (eq. 15's
            n_max): the fit stops there. The fit always stops at ¼ of the sampling rate (the
            linear interpolation of a resampled file damps what lies above) and starts where
            the PSD has 8 bins per unit 1/L (below that a window's main lobe biases it).
    """
    h = np.asarray(h, np.float64).reshape(-1)
    length = (h.size - 1) * dx
    lo = max(ISO_BAND[0], (2.0 if periodic else 8.0) / length)
    hi = min(ISO_BAND[1], 0.25 / dx, np.inf if n_max is None else float(n_max))
    n, g = road_psd(h[:-1] if periodic else h, dx, periodic=periodic)
    try:
        gd, w = fit_iso8608(n, g, band=(lo, hi))
    except InputError:  # too short or too coarse a road: nothing to fit
        gd, w = math.nan, math.nan
    try:
        roughness = iri(h, dx)
    except InputError:
        roughness = math.nan
    body = h[:-1] if periodic else h
    return RoadDescriptors(
        iri_m_per_km=roughness, gd_n0_m3=gd, waviness=w,
        iso_class=iso_class_of(gd) if math.isfinite(gd) else None,
        rms_height_m=float(np.sqrt(np.mean((body - body.mean()) ** 2))),
        length_m=float(length), band=(float(lo), float(hi)))


class RoadSet(NamedTuple):
    """The roads the ``road`` command shows: one roughness (or one measured road) × seeds.

    Attributes:
        label: ``"K = 2"``, ``"ISO 8608 class B"`` or the road file's name.
        k: eq. 15's K (``None`` for a measured road).
        seeds: ``(S,)`` road seeds (a measured road: its one row, whatever the seed).
        x: ``(M + 1,)`` distance from the road's start, m (x_k = k·dt·v).
        heights: ``(S, M + 1)`` heights under the tyre, m, in the run's dtype.
        psd_n, psd: the displacement PSD (cycles/m, m³) averaged over the seeds: the exact
            periodogram for eq. 15 (up to n_max), the windowed one for a measured road.
        model_gd_n0: the G_d(n0) (m³) of the line to draw: eq. 15's 2^(2K−1)·10⁻⁶, or the
            fitted one of a measured road.
        descriptors: one :class:`RoadDescriptors` per seed.
        model_waviness: that line's w, G_d(n) = G_d(n0)·(n/n0)^−w: the road's own (eq. 15's
            ``waviness``) or the fitted one of a measured road.
        measured: a road file's road, not eq. 15's.
    """

    label: str
    k: float | None
    seeds: np.ndarray
    x: np.ndarray
    heights: np.ndarray
    psd_n: np.ndarray
    psd: np.ndarray
    model_gd_n0: float
    descriptors: list
    model_waviness: float = 2.0
    measured: bool = False


def road_sets(scenario, seeds, roads=None, *, dtype=np.float32) -> list[RoadSet]:
    """Sample, analyse and describe roads at ``scenario``'s speed and time step.

    Args:
        scenario: a :class:`~qcm_jax.types.Scenario`; its road is a measured one when
            ``scenario.road.profile`` is set (then ``roads`` must be None).
        seeds: ``(S,)`` road seeds.
        roads: ``[(label, K), ...]`` eq. 15 roughnesses to draw with ``scenario.road``'s other
            settings (length, n_max, n0, waviness); default the scenario's own road.
        dtype: of the samples (float32 is what a float32 simulation drives).
    """
    from qcm_jax.road import (periodogram, psd_at_n0, road_grid, road_k, road_samples,
                              whole_blocks)
    from qcm_jax.simulate import kernel_name, road_buffer, step_bucket

    spec, speed, dt = scenario.road, float(scenario.speed), float(scenario.dt)
    seeds = np.atleast_1d(np.asarray(seeds))
    n_samples, length = road_grid(spec, speed, dt)
    x = np.arange(n_samples + 1) * dt * speed
    dx = speed * dt
    if spec.profile is not None:
        if roads is not None:
            raise ValueError("roads: a measured road replaces the eq. 15 roughnesses")
        h = np.asarray(road_samples(spec, seeds[:1], speed, dt, dtype=dtype))
        desc = describe(h[0], dx, periodic=False)
        n, g = road_psd(h[0], dx, periodic=False)
        keep = n <= 0.25 / dx
        return [RoadSet(spec.profile.source, None, seeds[:1], x, h, n[keep], g[keep],
                        desc.gd_n0_m3, [desc], model_waviness=desc.waviness, measured=True)]
    if roads is None:
        roads = [(f"K = {road_k(spec):g}", road_k(spec))]
    out = []
    for label, k in roads:
        one = spec._replace(k=float(k), iso_class=None)
        # The closed period through the simulation's own road program and buffer length (the
        # road's layout is data): a run that describes its roads and simulates them compiles
        # one road program, not two. The same numbers as road_samples'.
        closed = scenario._replace(road=one, transient="include")
        buffer = step_bucket(n_samples + 1, kernel_name())
        h = np.asarray(road_buffer(closed, whole_blocks(seeds), dtype, buffer))
        h = h[: seeds.size, : n_samples + 1]
        n, g = periodogram(h, length)
        keep = n <= one.n_max * (1 + 1e-9)
        desc = [describe(row, dx, periodic=True, n_max=one.n_max) for row in h]
        out.append(RoadSet(label, float(k), seeds, x, h, n[keep], g[keep],
                           float(psd_at_n0(k)), desc, model_waviness=float(one.waviness)))
    return out
