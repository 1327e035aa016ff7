"""The frequency-domain method: periodic steady-state RMS from the transfer functions.

An eq. 15 road is a sum of cosines with amplitudes A_i at the temporal frequencies
ω_i = 2π n_i v. A linear system in periodic steady state answers each with |H(jω_i)|·A_i, and
over one road period the cross terms vanish (Parseval), so

    RMS y = sqrt( Σ_i |H_y(jω_i)|² A_i² / 2 )

exactly, whatever the phases: the steady-state RMS of a harmonic-superposition road does not
depend on its seed at all. What the time-domain simulation adds is the start from rest (the
transient) and the sampling; with the transient discarded on a long road both agree (tested).

It is both an independent check on the time-domain kernel and a fast path for optimization:
its cost is n_designs × N real rational evaluations (|H|², no complex division), with no time
loop.
"""

from __future__ import annotations

import functools
import math
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from qcm_jax import road as road_lib
from qcm_jax.types import LANES, STATUS_NONFINITE, STATUS_OK, Metrics, Scenario, Vehicle
from qcm_jax.vehicle import mode_frequencies_hz, power_gains, transfer_functions
from qcm_jax.weighting import wk_response

__all__ = ["FrequencyResponses", "RESPONSE_FREQUENCIES_HZ", "frequency_responses",
           "harmonic_frequencies_hz", "spectral_rms", "spectral_metrics"]


def harmonic_frequencies_hz(scenario, *, xp=np) -> tuple[np.ndarray, np.ndarray]:
    """(f_i in Hz, A_i in m) of the road the time-domain simulation drives over, float64
    (``xp=jnp``: the amplitudes as a JAX array, where the road's roughness is traced)."""
    _, length = road_lib.road_grid(scenario.road, scenario.speed, scenario.dt)
    amps = road_lib.harmonic_amplitudes(scenario.road, length, xp=xp)
    n = np.arange(1, amps.shape[0] + 1) / length
    return n * scenario.speed, amps


class FrequencyResponses(NamedTuple):
    """|H(j 2π f)| per unit road displacement of each design (:func:`frequency_responses`).

    Attributes:
        frequency_hz: ``(n_freq,)`` Hz.
        acc: ``(n_designs, n_freq)`` |z̈_s/h|, (m/s²)/m (W_k-weighted if asked).
        fdyn: ``(n_designs, n_freq)`` |F_dyn/h|, N/m.
        modes_hz: ``(n_designs, 2)`` undamped bounce and wheel-hop frequencies, Hz.
    """

    frequency_hz: np.ndarray
    acc: np.ndarray
    fdyn: np.ndarray
    modes_hz: np.ndarray


# The figure's axis: 0.1–100 Hz, from below the sprung mode to past W_k's upper band edge.
RESPONSE_FREQUENCIES_HZ = np.logspace(-1, 2, 1200)


def frequency_responses(vehicle: Vehicle, k_s, b_s, frequency_hz=RESPONSE_FREQUENCIES_HZ, *,
                        weighted: bool = False) -> FrequencyResponses:
    """Closed-form frequency responses of designs (:func:`~qcm_jax.vehicle.transfer_functions`).

    Args:
        vehicle: the quarter car.
        k_s, b_s: ``(n_designs,)`` N/m and N·s/m.
        frequency_hz: ``(n_freq,)`` real frequencies, Hz.
        weighted: multiply the acceleration by ISO 2631-1 W_k (as ``comfort = "weighted"``).
    """
    f = np.asarray(frequency_hz, np.float64)
    k_s = np.atleast_1d(np.asarray(k_s, np.float64))
    b_s = np.atleast_1d(np.asarray(b_s, np.float64))
    h_acc, h_fdyn, _ = transfer_functions(vehicle, k_s[:, None], b_s[:, None], 2j * np.pi * f)
    if weighted:
        h_acc = h_acc * np.asarray(wk_response(f))
    return FrequencyResponses(f, np.abs(h_acc), np.abs(h_fdyn), mode_frequencies_hz(vehicle, k_s))


@partial(jax.jit, static_argnames=("weighted",))
def spectral_rms(k_s, b_s, freqs_hz, amplitudes, *, vehicle, weighted: bool = False):
    """Steady-state RMS of [z̈_s, F_dyn, travel] for each design.

    A ``lax.scan`` over the harmonics accumulates Σ_i |H(jω_i)|² A_i²/2 for all designs at
    once (vectorized over designs, nothing of size designs × harmonics is ever stored: ~3×
    faster than summing a (designs, harmonics) array, and as accurate, the float32 error being
    the gains' own ~1e-5).

    Args:
        k_s, b_s: ``(n_designs,)`` N/m and N·s/m.
        freqs_hz: ``(N,)`` road harmonics' temporal frequencies, Hz.
        amplitudes: ``(N,)`` their amplitudes A_i, m.
        vehicle: :class:`~qcm_jax.types.Vehicle` (data: its fields may be traced).
        weighted: apply ISO 2631-1 W_k to the acceleration.

    Returns:
        ``(acc_rms, fdyn_rms, travel_rms)``, each ``(n_designs,)``, in m/s², N, m.
    """
    dtype = k_s.dtype
    freqs_hz = freqs_hz.astype(dtype)
    omega = (2.0 * math.pi) * freqs_hz
    power = 0.5 * amplitudes.astype(dtype) ** 2
    if weighted:
        w = wk_response(freqs_hz)
        acc_power = power * (w.real**2 + w.imag**2)
    else:
        acc_power = power

    def add(sums, harmonic):
        w, p_acc, p = harmonic
        g_acc, g_fdyn, g_travel = power_gains(vehicle, k_s, b_s, w)
        return (sums[0] + g_acc * p_acc, sums[1] + g_fdyn * p, sums[2] + g_travel * p), None

    zeros = jnp.zeros_like(k_s)
    sums, _ = lax.scan(add, (zeros, zeros, zeros), (omega, acc_power, power))
    return tuple(jnp.sqrt(x) for x in sums)


@partial(jax.jit, static_argnames=("weighted",))
def _spectral_batch(k_s, b_s, freqs_hz, amplitudes, vehicle, *, weighted):
    return jnp.stack(spectral_rms(k_s, b_s, freqs_hz, amplitudes, vehicle=vehicle,
                                  weighted=weighted))


@functools.lru_cache(maxsize=32)
def _harmonics(road, speed: float, dt: float, dtype):
    """The road's harmonics as device arrays, made once per road/speed/dtype."""
    freqs, amps = harmonic_frequencies_hz(Scenario(road=road, speed=speed, dt=dt))
    return jnp.asarray(freqs, dtype), jnp.asarray(amps, dtype)


def _vehicle_data(vehicle: Vehicle, dtype) -> Vehicle:
    """The vehicle as arrays of ``dtype`` (F_stat resolved): one program for every vehicle."""
    return Vehicle(*(np.asarray(x, dtype) for x in (
        vehicle.sprung_mass, vehicle.unsprung_mass, vehicle.tyre_stiffness, vehicle.g,
        vehicle.static_load, vehicle.tyre_damping)))


def _pad(x, size):
    """Pad the leading axis to ``size`` by repeating the last row (valid, finite values)."""
    extra = size - x.shape[0]
    return x if extra <= 0 else np.concatenate([x, np.repeat(x[-1:], extra, axis=0)], axis=0)


def spectral_metrics(scenario, k_s, b_s, seeds, *, dtype=jnp.float32, max_batch=None):
    """:class:`~qcm_jax.simulate.Metrics` by the spectral method, ``(n_seeds, n_designs)``.

    The values repeat along the seed axis (the steady state does not depend on the phases);
    ``fdyn_max``, ``travel_max`` and ``liftoff_fraction`` are NaN: they need the phases and a
    time history.
    Fields are numpy arrays, as from the time-domain method. It runs on one device (splitting
    the designs over two CPU devices measured no faster). Designs go in chunks of at most
    ``max_batch`` (default 4,096), padded to whole SIMD vectors so that every design takes the
    same instructions whatever the batch.
    """
    dtype = np.dtype(dtype)
    freqs, amps = _harmonics(scenario.road, float(scenario.speed), float(scenario.dt), dtype)
    weighted = scenario.comfort == "weighted"
    k_s = np.asarray(k_s, dtype)
    b_s = np.asarray(b_s, dtype)
    n = k_s.shape[0]
    cap = 4096 if max_batch is None else max(1, int(max_batch))
    chunk = min(-(-cap // LANES) * LANES, -(-n // LANES) * LANES)
    parts = []
    for d0 in range(0, n, chunk):
        ks, bs = (_pad(x[d0 : d0 + chunk], chunk) for x in (k_s, b_s))
        parts.append(_spectral_batch(ks, bs, freqs, amps, _vehicle_data(scenario.vehicle, dtype),
                                     weighted=weighted))
    acc, fdyn, travel = np.concatenate([np.asarray(p) for p in parts], axis=1)[:, :n]
    n_seeds = len(np.atleast_1d(seeds))

    def tile(x):
        return np.broadcast_to(x[None, :], (n_seeds, x.shape[0])).copy()

    finite = np.isfinite(acc) & np.isfinite(fdyn) & np.isfinite(travel)
    status = np.where(finite, STATUS_OK, STATUS_NONFINITE).astype(np.int32)
    nan = np.full((n_seeds, n), np.nan, dtype)
    return Metrics(tile(acc), tile(fdyn), tile(travel), nan, nan, nan, tile(status))
