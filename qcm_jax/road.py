"""Random road profiles by harmonic superposition (eq. 15) and the ISO 8608 classes.

Eq. 15 (Agostinacchio et al. 2013) writes a road as a sum of cosines at the spatial frequencies
n_i = i·Δn, Δn = 1/L, with amplitudes

    A_i = √Δn · 2^K · 10⁻³ · n0 / n_i                                   (m)

and independent phases φ_i uniform on [0, 2π). The sum is written from i = 0, whose term
divides by zero (n_0 = 0); we start at i = 1, which is also what gives the road zero mean.

The implied one-sided displacement PSD is G_d(n) = A_i²/(2Δn) = 2^(2K−1)·10⁻⁶ (n0/n)² m³, so
G_d(n0) = 2^(2K−1)·10⁻⁶ m³. ISO 8608 writes the general road as G_d(n) = G_d(n0)·(n/n0)^−w with
a waviness w; eq. 15 is w = 2, and ``RoadSpec.waviness`` takes any w by

    A_i = √Δn · 2^K · 10⁻³ · (n0 / n_i)^(w/2)                           (m)

(the same G_d(n0); at w = 2 the very same arithmetic as eq. 15, bit for bit). ISO 8608's
class A has G_d(n0) ≤ 32·10⁻⁶ m³ and every later letter is 4× rougher, so K = 3 is the A/B
boundary and a class's geometric mean is K = 2.5 + index.
The paper calls K = 2 "A–B", yet its numbers come from eq. 15 with K = 2 (G_d(n0) = 8·10⁻⁶, the
middle of class A). We keep both: ``k`` reproduces the paper, ``iso_class`` uses the standard.

Sampling. The road is periodic with period L. On the uniform grid x_m = m·L/M the cosine sum
*is* an inverse real DFT, so one ``irfft`` per road seed synthesizes it exactly. The vehicle at
speed v samples the road every v·dt metres; we make that the grid by rounding the road to a
whole number of samples, M = round(L / (v·dt)), i.e. the road actually used has length
L' = M·v·dt (|L' − L| ≤ v·dt/2: 1.5 cm for the paper's case) and Δn = 1/L'. The time series has
M + 1 samples t_k = k·dt, k = 0 … M, covering the road from x = 0 to x = L' (the paper's
``t = 0:dt:L/v``; 8,334 samples for L = 250 m, v = 30 m/s, dt = 1 ms).

A measured road (``RoadSpec.profile``, :mod:`qcm_jax.profiles`) replaces the synthesis: its
grid and samples come from the profile, the same for every seed.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from qcm_jax import profiles
from qcm_jax.programs import Program
from qcm_jax.threefry import THREEFRY_UNROLLED
from qcm_jax.types import ISO_CLASSES, RoadSpec

__all__ = [
    "RoadSpec",
    "ISO_CLASSES",
    "iso_class_psd",
    "k_from_psd",
    "psd_at_n0",
    "road_k",
    "harmonic_count",
    "road_grid",
    "road_phases",
    "harmonic_amplitudes",
    "synthesize",
    "spectrum",
    "direct_sum",
    "road_samples",
    "road_samples_from",
    "road_inputs",
    "whole_blocks",
    "drive_rows",
    "drive_index",
    "periodogram",
    "validate_road",
    "ROAD_STREAM",
]

# All road phases derive from this stream: jax.random.fold_in(PRNGKey(ROAD_STREAM), seed).
ROAD_STREAM = 8608


def iso_class_psd(letter: str) -> tuple[float, float, float]:
    """ISO 8608 G_d(n0) in m³ for a class: (lower limit, geometric mean, upper limit).

    Class A's lower limit is open in the standard; we report half its mean, the rule the other
    classes follow.
    """
    letter = str(letter).upper()
    if len(letter) != 1 or letter not in ISO_CLASSES:
        raise ValueError(f"iso_class = {letter!r}: expected one letter of A–H")
    mean = 16e-6 * 4.0 ** ISO_CLASSES.index(letter)
    return mean / 2.0, mean, mean * 2.0


def psd_at_n0(k) -> float:
    """G_d(n0) = 2^(2K−1)·10⁻⁶ m³ of an eq. 15 road with constant K."""
    return 2.0 ** (2.0 * np.asarray(k) - 1.0) * 1e-6


def k_from_psd(gd_n0) -> float:
    """Inverse of :func:`psd_at_n0`: the K whose road has G_d(n0) = ``gd_n0`` m³."""
    return (np.log2(np.asarray(gd_n0) / 1e-6) + 1.0) / 2.0


def road_k(spec: RoadSpec):
    """The K actually used: ``spec.k``, or the geometric mean of ``spec.iso_class``.

    A float, or ``spec.k`` itself where it is an array (traced under ``jax.grad``/``vmap``).
    """
    if spec.iso_class:
        return float(k_from_psd(iso_class_psd(spec.iso_class)[1]))
    return float(spec.k) if isinstance(spec.k, (int, float)) else spec.k


def harmonic_count(spec: RoadSpec) -> int:
    """N = n_max / Δn harmonics, i = 1 … N (fixed by the nominal length)."""
    return int(math.floor(spec.n_max * spec.length + 1e-9))


def road_grid(spec: RoadSpec, speed: float, dt: float) -> tuple[int, float]:
    """(M, L'): samples per road period at this speed and the road length actually used (m).

    For a measured road: its last sample index and the length driven
    (:func:`qcm_jax.profiles.profile_grid`)."""
    if spec.profile is not None:
        return profiles.profile_grid(spec.profile, speed, dt)
    samples = max(int(round(spec.length / (speed * dt))), 1)
    return samples, samples * speed * dt


def road_phases(key: jax.Array, seeds, n_harmonics: int) -> jax.Array:
    """Phases φ_i ~ U[0, 2π) for each road seed, shape ``(n_seeds, n_harmonics)``, float32.

    Every seed has its own key, ``fold_in(key, seed)``, so a road never depends on which other
    seeds are in the batch. The phases are always drawn in float32 so that float32 and float64
    simulations drive over the same road.
    """
    seeds = jnp.asarray(seeds, dtype=jnp.uint32).reshape(-1)
    key = _unrolled(key)

    def one(seed):
        u = jax.random.uniform(jax.random.fold_in(key, seed), (n_harmonics,), jnp.float32)
        return (2.0 * np.pi) * u

    return jax.vmap(one)(seeds)


def _unrolled(key: jax.Array) -> jax.Array:
    """A Threefry key (raw ``uint32 (2,)`` or typed) as the same key of the unrolled generator:
    the same bits, one fused kernel instead of two rolled loops (the phases' program 0.34 ->
    0.14 s to compile, ~4× faster a road). Another generator's key is left as it is."""
    typed = jnp.issubdtype(key.dtype, jax.dtypes.prng_key)
    if typed and str(jax.random.key_impl(key)) != "threefry2x32":
        return key
    return jax.random.wrap_key_data(jax.random.key_data(key), impl=THREEFRY_UNROLLED)


def harmonic_amplitudes(spec: RoadSpec, road_length: float, *, xp=np):
    """A_i of eq. 15 for i = 1 … N on a road of length ``road_length`` (m). ``(N,)``.

    With waviness w ≠ 2 the ISO 8608 amplitudes √Δn·2^K·10⁻³·(n0/n_i)^(w/2) (same G_d(n0)).
    numpy float64 by default; ``xp=jnp`` where K, n0 or w are traced (the roughness is data,
    it fixes no shape), in the default float dtype.
    """
    if spec.profile is not None:
        raise ValueError(f"road = {spec.profile.source}: a measured road has no eq. 15 "
                         "harmonics (the spectral method needs a synthetic road)")
    n_harm = harmonic_count(spec)
    dn = 1.0 / road_length
    n_i = np.arange(1, n_harm + 1, dtype=np.float64) * dn
    w = spec.waviness
    if isinstance(w, (int, float)) and float(w) == 2.0:  # eq. 15, its own arithmetic
        return math.sqrt(dn) * 2.0 ** road_k(spec) * 1e-3 * spec.n0 / xp.asarray(n_i)
    return math.sqrt(dn) * 2.0 ** road_k(spec) * 1e-3 * (spec.n0 / xp.asarray(n_i)) ** (0.5 * w)


def synthesize(amplitudes: jax.Array, phases: jax.Array, n_samples: int) -> jax.Array:
    """The cosine sum on the grid x_m = m·L/M by one inverse real FFT.

    h_m = Σ_i A_i cos(2π i m / M + φ_i), i = 1 … N, m = 0 … M−1, needs M > 2N.

    Args:
        amplitudes: ``(N,)`` A_i in m.
        phases: ``(..., N)`` φ_i in rad.
        n_samples: M.

    Returns:
        ``(..., M)`` heights in m, in the dtype of ``amplitudes``.
    """
    return _irfft(spectrum(amplitudes, phases, n_samples), n_samples)


def spectrum(amplitudes: jax.Array, phases: jax.Array, n_samples: int) -> jax.Array:
    """:func:`synthesize`'s half spectrum, ``(..., M // 2 + 1)`` complex: bin i of the inverse
    real FFT holds X_i = (M/2)·A_i·e^{iφ_i} for i = 1 … N, the other bins zero."""
    n_harm = amplitudes.shape[-1]
    if n_samples <= 2 * n_harm:
        raise ValueError(f"synthesize: {n_samples} samples cannot hold {n_harm} harmonics")
    real = jnp.asarray(amplitudes).dtype
    phases = phases.astype(real)
    # irfft(X)[m] = (1/M)[X_0 + 2 Σ Re(X_i e^{2πi·im/M}) + …]: X_i = (M/2)·A_i·e^{iφ_i}.
    coeffs = (0.5 * n_samples) * amplitudes * jnp.exp(1j * phases)
    # Bins 0 and N+1 … M/2 are zero. Padded rather than scattered into a zero spectrum: the
    # same numbers, ~20 µs a road less (the scatter was a kernel of its own).
    edges = [(0, 0)] * (coeffs.ndim - 1) + [(1, n_samples // 2 - n_harm)]
    return jnp.pad(coeffs, edges)


def _irfft(half_spectrum, n_samples: int):
    real = jnp.real(half_spectrum).dtype
    return jnp.fft.irfft(half_spectrum, n=n_samples, axis=-1).astype(real)


def direct_sum(amplitudes, phases, x, road_length: float):
    """Eq. 15 evaluated term by term at positions ``x`` (m), numpy float64: the reference."""
    amplitudes = np.asarray(amplitudes, np.float64)
    phases = np.asarray(phases, np.float64)
    n = np.arange(1, amplitudes.shape[-1] + 1) / road_length
    arg = 2 * np.pi * np.asarray(x, np.float64)[..., :, None] * n + phases[..., None, :]
    return (amplitudes * np.cos(arg)).sum(-1)


def road_samples(
    spec: RoadSpec,
    seeds,
    speed: float,
    dt: float,
    *,
    dtype=jnp.float32,
    key: jax.Array | None = None,
) -> jax.Array:
    """Road heights under the tyre at t_k = k·dt, k = 0 … M, for each seed.

    Args:
        spec: the road (``k`` and ``n0`` may be traced).
        seeds: ``(n_seeds,)`` non-negative integers.
        speed: v in m/s. dt: time step in s.
        dtype: float32 or float64.
        key: the road stream key; default ``PRNGKey(ROAD_STREAM)``.

    Returns:
        ``(n_seeds, M + 1)`` heights h in m; the last sample closes the period (equals the first).
        With ``spec.profile`` set, the measured road (:func:`qcm_jax.profiles.profile_samples`)
        in every row, whatever the seed.
    """
    if spec.profile is not None:
        row = profiles.profile_samples(spec.profile, speed, dt)
        n_seeds = np.atleast_1d(np.asarray(seeds)).size
        return jnp.asarray(np.broadcast_to(row, (n_seeds, row.size)), dtype)
    n_samples, length = road_grid(spec, speed, dt)
    traced = any(isinstance(x, jax.core.Tracer) for x in (road_k(spec), spec.n0,
                                                          spec.waviness))
    amps = harmonic_amplitudes(spec, length, xp=jnp if traced else np)
    return road_samples_from(amps, seeds, n_samples, dtype=dtype, key=key)


def road_samples_from(amplitudes, seeds, n_samples: int, *, dtype=jnp.float32,
                      key: jax.Array | None = None) -> jax.Array:
    """:func:`road_samples` from the amplitudes A_i ``(N,)`` (m) and M = ``n_samples``.

    :func:`_roads`' compiled programs (the phases, the spectrum, the FFT and the closed
    period), the number of seeds rounded up to a multiple of
    :data:`SEED_BLOCK`: the amplitudes are data, so a new roughness (K, n0, ISO class)
    compiles nothing, and one road or eight share a program (a road never depends on the
    other seeds of its batch, so the padding rows change nothing).
    """
    seeds = np.atleast_1d(np.asarray(seeds)).reshape(-1)
    n = seeds.size
    padded = whole_blocks(seeds)
    # Host conversions and the default key made inside the program: each eager JAX operation
    # is a small program of its own to trace and look up (~20-50 ms each in a fresh process).
    xp = jnp if isinstance(amplitudes, jax.core.Tracer) else np
    amplitudes = xp.asarray(amplitudes, dtype)
    h = _roads(key, np.asarray(padded, dtype=np.uint32), amplitudes,
               drive_index(n_samples, None).astype(np.int32), n_samples)
    return h if padded.size == n else h[:n]


# Seeds are synthesized in batches of a multiple of this many (one to eight roads: one program).
SEED_BLOCK = 8


def whole_blocks(seeds) -> np.ndarray:
    """``seeds (n,)`` padded with copies of the last to a multiple of :data:`SEED_BLOCK`.

    :func:`road_samples` of the padded seeds, first n rows taken on the host, are the rows of
    the seeds themselves (a road is its own seed's only), without the small program that
    trims a device array to n rows (one per n).
    """
    seeds = np.atleast_1d(np.asarray(seeds)).reshape(-1)
    return np.pad(seeds, (0, -seeds.size % SEED_BLOCK), mode="edge") if seeds.size else seeds


def drive_index(n_samples: int, n_settle: int | None) -> np.ndarray:
    """Which sample of the period m = 0 … M−1 a car drives at each input step, ``(T_in,)``.

    ``n_settle = None``: the road from x = 0 to x = L', the closed period (M + 1 samples, the
    last the first again). Otherwise the road is periodic: first its last ``n_settle`` samples
    as a lead-in (wrapping round as often as needed), then exactly one period.
    """
    if n_settle is None:
        return np.arange(n_samples + 1) % n_samples
    return np.concatenate([np.arange(-n_settle, 0) % n_samples, np.arange(n_samples)])


def drive_rows(roads, n_settle: int | None):
    """Road rows ``(n, M + 1)`` (a closed period) as a car drives them, ``(n, T_in)``
    (:func:`drive_index`; ``n_settle = None``: the rows as they are)."""
    if n_settle is None:
        return roads
    return roads[..., drive_index(roads.shape[-1] - 1, n_settle)]


def road_inputs(spec: RoadSpec, seeds, speed: float, dt: float, *, n_settle: int | None,
                length: int, dtype=jnp.float32, key: jax.Array | None = None) -> jax.Array:
    """:func:`drive_rows` of :func:`road_samples`, zero-padded to ``length`` samples:
    ``(n_seeds, length)`` on the device, made by :func:`_roads`' compiled programs.

    The simulation driver's road buffer: synthesis, lead-in and padding with no trip through
    the host (a Monte Carlo chunk of ~2,000 roads is ~65 MB each way). The same numbers as
    ``drive_rows(road_samples(...))``, padded. The rows are not rounded up to
    :data:`SEED_BLOCK` (the driver's chunks have shapes of their own); a measured road is
    not handled here (:func:`road_samples` returns it).
    """
    n_samples, road_length = road_grid(spec, speed, dt)
    amps = np.asarray(harmonic_amplitudes(spec, road_length), dtype)  # a concrete spec
    seeds = np.atleast_1d(np.asarray(seeds, dtype=np.uint32)).reshape(-1)
    index = drive_index(n_samples, n_settle)
    if index.size > length:
        raise ValueError(f"road_inputs: length = {length} cannot hold the {index.size} "
                         "samples driven")
    index = np.concatenate([index, np.full(length - index.size, n_samples)]).astype(np.int32)
    return _roads(key, seeds, amps, index, n_samples)


def _roads(key, seeds, amps, index, n_samples: int):
    """Roads of ``seeds`` as ``(n_seeds, len(index))`` samples: the period h_0 … h_{M−1} and a
    zero as h_M, taken at ``index`` (ints in 0 … M): a closed period, a lead-in and a period,
    zero padding, whatever the caller lays out (the layout is data: a lead-in, a padded
    buffer or a closed period of one length share the programs).

    Three compiled programs, the phases (per N and number of seeds), the half spectrum (per
    M and N) and the inverse FFT with the layout (per M and length). Measured at 1,985 roads
    of M = 8,333 (a Monte Carlo chunk), 25 calls each: 62–67 µs a road, every call. Joined,
    XLA:CPU ran some calls ~1.7× slower: the FFT in one program after the spectrum's fusion
    took 54 µs a road in some calls and ~100 in others (mean ~75; the FFT alone or the FFT
    with the layout: 43 / 54 µs, every call); the phases fused into the spectrum hash
    element by element (~1.6×), and behind a ``lax.cond`` that keeps them apart the spectrum
    took ~100 every call.
    """
    phases = _phases(key, seeds, n_harmonics=amps.shape[0])
    return _layout(_spectrum(phases, amps, n_samples=n_samples), index, n_samples=n_samples)


def _programs_held() -> int:
    """Compiled road programs this process holds (tests: a repeat call adds none)."""
    return sum(p._cache_size() for p in (_phases, _spectrum, _layout))


@functools.partial(Program, static_argnames=("n_harmonics",))
def _phases(key, seeds, *, n_harmonics):
    key = jax.random.PRNGKey(ROAD_STREAM) if key is None else key
    return road_phases(key, seeds, n_harmonics)


@functools.partial(Program, static_argnames=("n_samples",))
def _spectrum(phases, amps, *, n_samples):
    return spectrum(amps, phases, n_samples)


@functools.partial(Program, static_argnames=("n_samples",))
def _layout(half_spectrum, index, *, n_samples):
    # One gather from the period and a zero column (index M) lays out lead-in, period and
    # padding: 2 kernels where slices, a concatenation and a pad were 4.
    h = _irfft(half_spectrum, n_samples)
    h = jnp.concatenate([h, jnp.zeros_like(h[..., :1])], axis=-1)
    return jnp.take(h, index, axis=-1, mode="clip")


def periodogram(h, road_length: float):
    """One-sided displacement periodogram of road samples over one period.

    Args:
        h: ``(..., M + 1)`` samples from :func:`road_samples` (the last closes the period).
        road_length: L' in m.

    Returns:
        ``(n, G)``: spatial frequencies n_i = i/L' (cycles/m, i ≥ 1) and G_d(n_i) in m³,
        averaged over leading axes; on eq. 15's own grid G equals A_i²/(2Δn) exactly.
    """
    h = np.asarray(h, np.float64)[..., :-1]
    n_samples = h.shape[-1]
    dx = road_length / n_samples
    psd = 2.0 * np.abs(np.fft.rfft(h, axis=-1)) ** 2 * dx / n_samples
    psd = psd.reshape(-1, psd.shape[-1]).mean(0)
    n = np.fft.rfftfreq(n_samples, dx)
    return n[1:], psd[1:]


def validate_road(spec: RoadSpec, speed: float, dt: float) -> None:
    """Raise ``ValueError`` naming the parameter when a road cannot be sampled as asked."""
    if spec.profile is not None:
        for name, value in (("speed", speed), ("dt", dt)):
            if not math.isfinite(float(value)) or float(value) <= 0:
                raise ValueError(f"{name} = {value:g}: must be a finite number > 0")
        profiles.check_profile(spec.profile, speed, dt)
        return
    for name, value in (("length", spec.length), ("n_max", spec.n_max), ("n0", spec.n0),
                        ("speed", speed), ("dt", dt)):
        v = float(value)
        if not math.isfinite(v) or v <= 0:
            raise ValueError(f"{name} = {value:g}: must be a finite number > 0")
    w = spec.waviness
    if isinstance(w, (int, float)) and not (math.isfinite(w) and 0 <= w <= 10):
        raise ValueError(f"waviness = {w:g}: must be a number in [0, 10] (ISO 8608: ~1.5–3.5)")
    if spec.iso_class:
        iso_class_psd(spec.iso_class)
    elif not math.isfinite(float(spec.k)):
        raise ValueError(f"road_k = {spec.k}: must be a finite number")
    if harmonic_count(spec) < 1:
        raise ValueError(
            f"length = {spec.length:g} m: with n_max = {spec.n_max:g} cycles/m the road has no "
            f"harmonic; the length must be at least 1/n_max = {1 / spec.n_max:g} m"
        )
    # Each harmonic must sit below the sampling Nyquist frequency: n_max·v < 1/(2·dt).
    dt_max = 1.0 / (2.0 * spec.n_max * speed)
    n_samples, _ = road_grid(spec, speed, dt)
    if n_samples <= 2 * harmonic_count(spec):
        raise ValueError(
            f"dt = {dt:g} s: too coarse for the road's highest temporal frequency "
            f"n_max·v = {spec.n_max * speed:g} Hz; use dt < {dt_max:.6g} s"
        )
