"""ISO 2631-1:1997 frequency weighting W_k (vertical acceleration, seated posture).

The comfort criterion ``--comfort weighted`` uses the frequency-weighted RMS
acceleration a_w (ISO 2631-1:1997, clause 6.4.1, eq. 1): the body acceleration is
passed through W_k before the RMS is taken. Annex A (normative) defines W_k as the
product of four analogue sections, with s = j 2π f:

- band-limiting high-pass  H_h(s) = s² / (s² + s ω1/Q1 + ω1²)
- band-limiting low-pass   H_l(s) = ω2² / (s² + s ω2/Q2 + ω2²)
- a-v transition           H_t(s) = (1 + s/ω3) / (1 + s/(Q4 ω4) + s²/ω4²)
- upward step              H_s(s) = (1 + s/(Q5 ω5) + s²/ω5²) / (1 + s/(Q6 ω6) + s²/ω6²) · (ω5/ω6)²

so that W_k = H_h · H_l · H_t · H_s. The factor (ω5/ω6)² makes the upward step rise
from 0.5 below f5 to 1 above f6; with it |W_k(5 Hz)| = 1.0388, matching Table 3's
1.039 (without it the values would be twice the table's).

Two views of the same filter are provided: a vectorized jnp frequency response for
spectral (frequency-domain) criteria, and a well-scaled 8-state numpy realization to
append to the vehicle model for time-domain simulation.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

__all__ = [
    "StateSpace",
    "series",
    "wk_magnitude",
    "wk_response",
    "wk_section_state_spaces",
    "wk_state_space",
]

# ISO 2631-1:1997, Annex A, table of transfer-function parameters, row W_k.
# Frequencies in Hz, quality factors dimensionless.
F1_HZ = 0.4  # band-limiting high-pass corner
Q1 = 1.0 / math.sqrt(2.0)  # Butterworth
F2_HZ = 100.0  # band-limiting low-pass corner
Q2 = 1.0 / math.sqrt(2.0)  # Butterworth
F3_HZ = 12.5  # a-v transition, numerator corner
F4_HZ = 12.5  # a-v transition, denominator (resonance) frequency
Q4 = 0.63
F5_HZ = 2.37  # upward step, numerator resonance
Q5 = 0.91
F6_HZ = 3.35  # upward step, denominator resonance
Q6 = 0.91

# Angular frequencies, rad/s.
OMEGA1 = 2.0 * math.pi * F1_HZ
OMEGA2 = 2.0 * math.pi * F2_HZ
OMEGA3 = 2.0 * math.pi * F3_HZ
OMEGA4 = 2.0 * math.pi * F4_HZ
OMEGA5 = 2.0 * math.pi * F5_HZ
OMEGA6 = 2.0 * math.pi * F6_HZ

WK_ORDER = 8


class StateSpace(NamedTuple):
    """Continuous-time SISO realization dx/dt = A x + B u, y = C x + D u.

    A: (n, n) 1/s; B: (n, 1); C: (1, n); D: (1, 1). All numpy float64.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray


def _check_real_frequency(frequency_hz: ArrayLike) -> Array:
    frequency_hz = jnp.asarray(frequency_hz)
    if not jnp.issubdtype(frequency_hz.dtype, jnp.floating):
        if jnp.issubdtype(frequency_hz.dtype, jnp.integer):
            return frequency_hz.astype(jnp.result_type(float))
        raise ValueError(
            f"frequency_hz must be a real array in Hz, got dtype {frequency_hz.dtype}; "
            "pass real frequencies, the j 2π factor is applied here"
        )
    return frequency_hz


def wk_response(frequency_hz: ArrayLike) -> Array:
    """Complex frequency response W_k(j 2π f) (ISO 2631-1:1997, Annex A).

    Args:
        frequency_hz: real array of any shape, Hz (negative values give the conjugate).

    Returns:
        Complex array of the same shape, dimensionless (weighted / unweighted
        acceleration); complex64 for float32 input, complex128 for float64.
    """
    frequency_hz = _check_real_frequency(frequency_hz)
    j = jnp.asarray(1j, dtype=jnp.result_type(frequency_hz.dtype, jnp.complex64))

    # Each section in the normalized variable x = s/ω, so every term is O(1) near its
    # corner and float32 keeps full relative precision from 0.01 Hz to 10 kHz.
    def normalized(f_hz: float) -> Array:
        return j * (frequency_hz / f_hz)

    x1 = normalized(F1_HZ)
    high_pass = x1 * x1 / (x1 * x1 + x1 / Q1 + 1.0)
    x2 = normalized(F2_HZ)
    low_pass = 1.0 / (x2 * x2 + x2 / Q2 + 1.0)
    x3 = normalized(F3_HZ)
    x4 = normalized(F4_HZ)
    transition = (1.0 + x3) / (1.0 + x4 / Q4 + x4 * x4)
    x5 = normalized(F5_HZ)
    x6 = normalized(F6_HZ)
    step = (1.0 + x5 / Q5 + x5 * x5) / (1.0 + x6 / Q6 + x6 * x6) * (F5_HZ / F6_HZ) ** 2
    return high_pass * low_pass * transition * step


def wk_magnitude(frequency_hz: ArrayLike) -> Array:
    """|W_k(j 2π f)|, dimensionless; same shape and real dtype as ``frequency_hz`` (Hz).

    Matches ISO 2631-1:1997 Table 3 (one-third-octave weighting factors) when evaluated
    at the nominal band centres.
    """
    return jnp.abs(wk_response(frequency_hz))


def _second_order_section(
    omega: float, quality: float, numerator: tuple[float, float, float]
) -> StateSpace:
    """Realize (b2 s² + b1 s + b0) / (s² + s ω/Q + ω²) with states scaled by ω.

    States q = ω² u / D(s) and v = (dq/dt)/ω, which gives
    A = ω [[0, 1], [-1, -1/Q]] and B = [0, ω]ᵀ: every entry is O(ω) rather than the
    O(ω²) of the controllable canonical form, which keeps the 12-state vehicle +
    weighting system well conditioned for the matrix exponential. The output is
    y = b2 u + (c0/ω²) q + (c1/ω) v with c1 s + c0 = N(s) - b2 D(s).
    """
    b2, b1, b0 = numerator
    c1 = b1 - b2 * omega / quality
    c0 = b0 - b2 * omega**2
    A = np.array([[0.0, omega], [-omega, -omega / quality]])
    B = np.array([[0.0], [omega]])
    C = np.array([[c0 / omega**2, c1 / omega]])
    D = np.array([[b2]])
    return StateSpace(A, B, C, D)


def series(first: StateSpace, second: StateSpace) -> StateSpace:
    """Series connection: ``first``'s output drives ``second``'s input.

    State vector [x_first, x_second]; transfer function G_second(s) · G_first(s).
    """
    A1, B1, C1, D1 = first
    A2, B2, C2, D2 = second
    n1, n2 = A1.shape[0], A2.shape[0]
    A = np.block([[A1, np.zeros((n1, n2))], [B2 @ C1, A2]])
    B = np.vstack([B1, B2 @ D1])
    C = np.hstack([D2 @ C1, C2])
    D = D2 @ D1
    return StateSpace(A, B, C, D)


def wk_section_state_spaces() -> tuple[StateSpace, StateSpace, StateSpace, StateSpace]:
    """The four Annex A sections (H_h, H_l, H_t, H_s), each a 2-state StateSpace."""
    high_pass = _second_order_section(OMEGA1, Q1, (1.0, 0.0, 0.0))
    low_pass = _second_order_section(OMEGA2, Q2, (0.0, 0.0, OMEGA2**2))
    # (1 + s/ω3) / (1 + s/(Q4 ω4) + s²/ω4²) = (ω4²/ω3 s + ω4²) / (s² + s ω4/Q4 + ω4²)
    transition = _second_order_section(OMEGA4, Q4, (0.0, OMEGA4**2 / OMEGA3, OMEGA4**2))
    # The (ω5/ω6)² factor cancels the ω6²/ω5² of the normalized form exactly.
    step = _second_order_section(OMEGA6, Q6, (1.0, OMEGA5 / Q5, OMEGA5**2))
    return high_pass, low_pass, transition, step


def wk_state_space() -> StateSpace:
    """Minimal 8-state continuous-time realization of W_k (ISO 2631-1:1997, Annex A).

    Input: unweighted acceleration, m/s²; output: W_k-weighted acceleration, m/s².
    States are ordered [high-pass (2), low-pass (2), a-v transition (2), upward
    step (2)], each pair scaled as in ``_second_order_section``. D = 0 because the
    low-pass and transition sections are strictly proper, so the weighted
    acceleration is a pure function of the state.

    Returns:
        StateSpace(A (8, 8) 1/s, B (8, 1), C (1, 8), D (1, 1)), numpy float64.
    """
    high_pass, low_pass, transition, step = wk_section_state_spaces()
    return series(series(series(high_pass, low_pass), transition), step)
