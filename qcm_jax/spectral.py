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

import math
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from qcm_jax import road as road_lib
from qcm_jax.vehicle import power_gains
from qcm_jax.weighting import wk_response

__all__ = ["harmonic_frequencies_hz", "spectral_rms", "spectral_metrics"]


def harmonic_frequencies_hz(scenario) -> tuple[np.ndarray, np.ndarray]:
    """(f_i in Hz, A_i in m) of the road the time-domain simulation drives over, float64."""
    _, length = road_lib.road_grid(scenario.road, scenario.speed, scenario.dt)
    amps = road_lib.harmonic_amplitudes(scenario.road, length)
    n = np.arange(1, amps.shape[0] + 1) / length
    return n * scenario.speed, amps


@partial(jax.jit, static_argnames=("vehicle", "weighted"))
def spectral_rms(k_s, b_s, freqs_hz, amplitudes, *, vehicle, weighted: bool = False):
    """Steady-state RMS of [z̈_s, F_dyn, travel] for each design.

    Args:
        k_s, b_s: ``(n_designs,)`` N/m and N·s/m.
        freqs_hz: ``(N,)`` road harmonics' temporal frequencies, Hz.
        amplitudes: ``(N,)`` their amplitudes A_i, m.
        vehicle: :class:`~qcm_jax.vehicle.Vehicle` (static).
        weighted: apply ISO 2631-1 W_k to the acceleration.

    Returns:
        ``(acc_rms, fdyn_rms, travel_rms)``, each ``(n_designs,)``, in m/s², N, m.
    """
    omega = (2.0 * math.pi) * freqs_hz.astype(k_s.dtype)
    g_acc, g_fdyn, g_travel = power_gains(vehicle, k_s[:, None], b_s[:, None], omega)
    if weighted:
        w = wk_response(freqs_hz.astype(k_s.dtype))
        g_acc = g_acc * (w.real**2 + w.imag**2)
    power = 0.5 * amplitudes * amplitudes

    def rms(gain):
        return jnp.sqrt(jnp.sum(gain * power, axis=-1))

    return rms(g_acc), rms(g_fdyn), rms(g_travel)


def spectral_metrics(scenario, k_s, b_s, seeds, *, dtype=jnp.float32, max_batch=None):
    """:class:`~qcm_jax.simulate.Metrics` by the spectral method, ``(n_seeds, n_designs)``.

    The values repeat along the seed axis (the steady state does not depend on the phases);
    ``fdyn_max`` and ``liftoff_fraction`` are NaN: they need the phases and a time history.
    Fields are numpy arrays, as from the time-domain method. It runs on one device: at
    ~1,000 designs a call, splitting them over two CPU devices measured no faster.
    """
    from qcm_jax.simulate import STATUS_NONFINITE, STATUS_OK, Metrics

    freqs, amps = harmonic_frequencies_hz(scenario)
    f = jnp.asarray(freqs, dtype)
    a = jnp.asarray(amps, dtype)
    weighted = scenario.comfort == "weighted"
    # ~1,000 designs × harmonics per call: intermediates stay in cache (measured fastest).
    chunk = 1024 if max_batch is None else max(1, int(max_batch))
    parts = []
    for d0 in range(0, len(k_s), chunk):
        parts.append(
            spectral_rms(
                jnp.asarray(k_s[d0 : d0 + chunk], dtype), jnp.asarray(b_s[d0 : d0 + chunk], dtype),
                f, a, vehicle=scenario.vehicle, weighted=weighted,
            )
        )
    acc, fdyn, travel = (jnp.concatenate(p) for p in zip(*parts))
    n_seeds = len(np.atleast_1d(seeds))

    acc, fdyn, travel = (np.asarray(a) for a in (acc, fdyn, travel))

    def tile(x):
        return np.broadcast_to(x[None, :], (n_seeds, x.shape[0])).copy()

    finite = np.isfinite(acc) & np.isfinite(fdyn) & np.isfinite(travel)
    status = np.where(finite, STATUS_OK, STATUS_NONFINITE).astype(np.int32)
    nan = np.full((n_seeds, acc.shape[0]), np.nan, np.dtype(dtype))
    fields = (tile(acc), tile(fdyn), tile(travel), nan, nan, tile(status))
    return Metrics(*(np.asarray(f) for f in fields))  # numpy, as the time-domain path
