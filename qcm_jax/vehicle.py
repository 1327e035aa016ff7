"""The quarter-car vehicle: parameters, designs and the continuous state space (eqs. 8–14).

A *vehicle* holds what the designer does not choose (masses, tyre, gravity); a *design* is the
suspension, given either as (natural frequency f_ns, damping ratio ξ_s) or as (k_s, b_s) and
converted both ways by eq. 14. Everything here is plain arithmetic on arrays so that designs can
be batched, vmapped and differentiated.

State vector (eq. 11):   x = [z_p, ż_p, z_s, ż_s]           (m, m/s, m, m/s)
Input:                   u = h, the road height under the tyre (m)
Outputs (eq. 13 + one):  y = [z̈_s, F_dyn, z_s − z_p]         (m/s², N, m)
with F_dyn = k_p (h − z_p) + c_p (ḣ − ż_p) the dynamic tyre force (positive = more load on the
road). The paper's tyre is a spring alone (c_p = 0). With a tyre damper c_p the road's velocity ḣ
is an input too, and it enters exactly where h does, scaled by the tyre's time constant
τ = c_p / k_p: ẋ = A x + B (h + τ ḣ), y = C x + D (h + τ ḣ) (see :func:`tyre_time_constant`).
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from qcm_jax.types import Vehicle

__all__ = [
    "Vehicle",
    "PAPER_VEHICLE",
    "OUTPUT_NAMES",
    "stiffness_damping",
    "frequency_ratio",
    "state_space",
    "tyre_time_constant",
    "transfer_functions",
    "power_gains",
    "mode_frequencies_hz",
    "validate_vehicle",
    "validate_design",
]

OUTPUT_NAMES = ("acc", "fdyn", "travel")


PAPER_VEHICLE = Vehicle()


def stiffness_damping(sprung_mass, natural_frequency_hz, damping_ratio):
    """Eq. 14 inverted: (f_ns, ξ_s) → (k_s, b_s).

    Args:
        sprung_mass: m_s in kg.
        natural_frequency_hz: f_ns in Hz, any shape.
        damping_ratio: ξ_s, dimensionless, broadcastable with ``natural_frequency_hz``.

    Returns:
        ``(k_s, b_s)`` in N/m and N·s/m: k_s = m_s (2π f_ns)², b_s = 2 ξ_s √(m_s k_s).
    """
    omega = 2.0 * math.pi * natural_frequency_hz
    k_s = sprung_mass * omega**2
    b_s = 2.0 * damping_ratio * sprung_mass * omega
    return k_s, b_s


def frequency_ratio(sprung_mass, suspension_stiffness, suspension_damping):
    """Eq. 14: (k_s, b_s) → (f_ns, ξ_s). ξ_s is NaN where k_s = 0 (no spring, no ratio)."""
    xp = jnp if isinstance(suspension_stiffness, jnp.ndarray) else np
    k_s = xp.asarray(suspension_stiffness)
    f_ns = xp.sqrt(k_s / sprung_mass) / (2.0 * math.pi)
    with np.errstate(divide="ignore", invalid="ignore"):
        xi = xp.where(k_s > 0, suspension_damping / (2.0 * xp.sqrt(sprung_mass * k_s)), xp.nan)
    return f_ns, xi


def state_space(vehicle: Vehicle, suspension_stiffness, suspension_damping, *, xp=jnp):
    """Continuous-time matrices of eqs. 12–13 (plus the travel output), batched over designs.

    Args:
        vehicle: the fixed parameters.
        suspension_stiffness: k_s, N/m, shape ``(...,)``.
        suspension_damping: b_s, N·s/m, same shape.
        xp: ``jax.numpy`` (default) or ``numpy``.

    Returns:
        ``A (..., 4, 4)``, ``B (..., 4, 1)``, ``C (..., 3, 4)``, ``D (..., 3, 1)`` with
        ẋ = A x + B (h + τ ḣ) and y = C x + D (h + τ ḣ), y = [z̈_s, F_dyn, z_s − z_p] and
        τ = c_p / k_p (:func:`tyre_time_constant`; 0 for the paper's undamped tyre, where this is
        ẋ = A x + B h exactly as eq. 12). The tyre damper's −c_p ż_p is in A and C.
    """
    k_s = xp.asarray(suspension_stiffness)
    b_s = xp.asarray(suspension_damping, dtype=k_s.dtype)
    m_s, m_p, k_p = vehicle.sprung_mass, vehicle.unsprung_mass, vehicle.tyre_stiffness
    c_p = vehicle.tyre_damping
    zero = xp.zeros_like(k_s)
    one = xp.ones_like(k_s)
    # Row by row exactly as eq. 12; the last row is also C's first row (eq. 13).
    acc_row = [k_s / m_s, b_s / m_s, -k_s / m_s, -b_s / m_s]
    A = xp.stack(
        [
            xp.stack([zero, one, zero, zero], -1),
            xp.stack([-(k_p + k_s) / m_p, -(b_s + c_p) / m_p, k_s / m_p, b_s / m_p], -1),
            xp.stack([zero, zero, zero, one], -1),
            xp.stack(acc_row, -1),
        ],
        -2,
    )
    B = xp.stack([zero, zero + k_p / m_p, zero, zero], -1)[..., None]
    C = xp.stack(
        [
            xp.stack(acc_row, -1),
            xp.stack([zero - k_p, zero - c_p, zero, zero], -1),
            xp.stack([-one, zero, one, zero], -1),
        ],
        -2,
    )
    D = xp.stack([zero, zero + k_p, zero], -1)[..., None]
    return A, B, C, D


def tyre_time_constant(vehicle: Vehicle):
    """τ = c_p / k_p in s: the road velocity's weight in the tyre's input h + τ ḣ.

    The tyre force k_p (h − z_p) + c_p (ḣ − ż_p) = k_p ((h + τ ḣ) − z_p) − c_p ż_p, so ḣ enters
    the state space through τ B and τ D (:func:`state_space`).
    """
    return vehicle.tyre_damping / vehicle.tyre_stiffness


def transfer_functions(vehicle: Vehicle, suspension_stiffness, suspension_damping, s):
    """Closed-form transfer functions from road height h to the three outputs.

    Eliminating z_s from eqs. 8–9 in the Laplace domain, with the tyre's impedance
    K_t(s) = k_p + c_p s (k_p for the paper's tyre), gives the common denominator
    Δ(s) = (m_p s² + K_t)(m_s s² + b_s s + k_s) + m_s s² (b_s s + k_s), and

        z̈_s / h  = K_t s² (b_s s + k_s) / Δ
        F_dyn / h = K_t s² [m_p (m_s s² + b_s s + k_s) + m_s (b_s s + k_s)] / Δ
        (z_s − z_p) / h = −K_t m_s s² / Δ

    These equal [C (sI − A)⁻¹ B + D](1 + τ s) of :func:`state_space` (tested); the closed form
    is the fast path of the spectral method.

    Args:
        suspension_stiffness, suspension_damping: k_s (N/m), b_s (N·s/m), broadcastable with s.
        s: complex Laplace variable (use 1j·ω, ω in rad/s), any broadcastable shape.

    Returns:
        ``(H_acc, H_fdyn, H_travel)`` complex arrays in (m/s²)/m, N/m and m/m.
    """
    m_s, m_p = vehicle.sprung_mass, vehicle.unsprung_mass
    k_s, b_s = suspension_stiffness, suspension_damping
    tyre = vehicle.tyre_stiffness + vehicle.tyre_damping * s  # K_t(s)
    s2 = s * s
    spring_damper = b_s * s + k_s
    sprung = m_s * s2 + spring_damper
    delta = (m_p * s2 + tyre) * sprung + m_s * s2 * spring_damper
    h_acc = tyre * s2 * spring_damper / delta
    h_fdyn = tyre * s2 * (m_p * sprung + m_s * spring_damper) / delta
    h_travel = -tyre * m_s * s2 / delta
    return h_acc, h_fdyn, h_travel


def power_gains(vehicle: Vehicle, suspension_stiffness, suspension_damping, omega):
    """|H(jω)|² of :func:`transfer_functions` in real arithmetic (the spectral method's need).

    With s = jω, T = k_p − m_p ω², t = c_p ω, S = k_s − m_s ω² and σ = b_s ω the denominator is
    Δ = [T S − m_s ω² k_s − t σ] + j [σ (T − m_s ω²) + t S], and |K_t|² = k_p² + t², so every
    |H|² is a ratio of sums of squares:

        |z̈_s/h|²  = |K_t|² ω⁴ (k_s² + σ²) / |Δ|²
        |F_dyn/h|² = |K_t|² ω⁴ {[m_p S + m_s k_s]² + (m_p + m_s)² σ²} / |Δ|²
        |travel/h|² = |K_t|² m_s² ω⁴ / |Δ|²

    The tyre damper's terms are added last, Im² expanded as a² + t S (2a + t S) with
    a = σ (T − m_s ω²), so that with c_p = 0 every operation is the undamped formula's and the
    values are its, bit for bit.
    No complex division: ~5× cheaper than squaring the complex responses (tested equal).

    Args:
        suspension_stiffness, suspension_damping: k_s (N/m), b_s (N·s/m), broadcastable.
        omega: real angular frequency, rad/s, broadcastable.

    Returns:
        ``(G_acc, G_fdyn, G_travel)`` real arrays in ((m/s²)/m)², (N/m)², (m/m)².
    """
    m_s, m_p, k_p = vehicle.sprung_mass, vehicle.unsprung_mass, vehicle.tyre_stiffness
    k_s, b_s = suspension_stiffness, suspension_damping
    t = vehicle.tyre_damping * omega  # Im K_t(jω)
    w2 = omega * omega
    tyre = k_p - m_p * w2
    damping2 = b_s * b_s * w2  # |b_s jω|²
    spring = k_s - m_s * w2  # S
    re = tyre * spring - m_s * w2 * k_s - t * (b_s * omega)
    a = b_s * omega * (tyre - m_s * w2)  # Im Δ without the tyre damper
    # |Δ|² with the damper's share of Im² added last (an exact zero for c_p = 0).
    delta2 = (re * re + damping2 * (tyre - m_s * w2) ** 2) + t * spring * (2.0 * a + t * spring)
    scale = ((k_p * w2) ** 2 + (t * w2) ** 2) / delta2
    g_acc = scale * (k_s * k_s + damping2)
    g_fdyn = scale * ((m_p * (k_s - m_s * w2) + m_s * k_s) ** 2 + (m_p + m_s) ** 2 * damping2)
    g_travel = scale * (m_s * m_s)
    return g_acc, g_fdyn, g_travel


def mode_frequencies_hz(vehicle: Vehicle, suspension_stiffness) -> np.ndarray:
    """Undamped natural frequencies of the two modes (sprung 'bounce', wheel 'hop'), Hz.

    Eigenvalues of the undamped mass–stiffness problem, computed in numpy float64 for
    validation and plotting. Returns shape ``(..., 2)``, ascending.
    """
    k_s = np.asarray(suspension_stiffness, dtype=np.float64)
    m_s, m_p, k_p = vehicle.sprung_mass, vehicle.unsprung_mass, vehicle.tyre_stiffness
    # det(K − ω² M) = 0 for M = diag(m_p, m_s), K = [[k_p + k_s, −k_s], [−k_s, k_s]].
    a = m_p * m_s
    b = -(m_p * k_s + m_s * (k_p + k_s))
    c = k_p * k_s
    disc = np.sqrt(np.maximum(b * b - 4 * a * c, 0.0))
    w2 = np.stack([(-b - disc) / (2 * a), (-b + disc) / (2 * a)], -1)
    return np.sqrt(np.maximum(w2, 0.0)) / (2 * math.pi)


def as_numbers(name: str, value) -> np.ndarray:
    """``value`` (a real number or an array of them) as float64, else a ``ValueError`` naming
    ``name``: a string, None or a complex number is refused here, not by numpy's message
    (numpy would even read ``"250"`` as 250 and let the string fail later)."""
    try:
        arr = np.asarray(value)
        if arr.dtype.kind in "iuf":
            return arr.astype(np.float64)
    except (TypeError, ValueError):
        pass
    shown = repr(value)
    shown = shown if len(shown) <= 60 else shown[:56] + " ..."
    raise ValueError(f"{name} = {shown}: expected a real number or an array of them")


def _check_positive(name: str, value) -> None:
    arr = as_numbers(name, value)
    if arr.size == 0:
        raise ValueError(f"{name}: no values given; expected at least one positive number")
    bad = ~np.isfinite(arr) | (arr <= 0)
    if bad.any():
        raise ValueError(f"{name} = {arr[bad].flat[0]:g}: must be a finite number > 0")


def validate_vehicle(vehicle: Vehicle) -> None:
    """Raise ``ValueError`` naming the parameter if a vehicle parameter is not physical."""
    _check_positive("sprung_mass", vehicle.sprung_mass)
    _check_positive("unsprung_mass", vehicle.unsprung_mass)
    _check_positive("tyre_stiffness", vehicle.tyre_stiffness)
    _check_positive("g", vehicle.g)
    c_p = as_numbers("tyre_damping", vehicle.tyre_damping)
    bad = ~np.isfinite(c_p) | (c_p < 0)
    if bad.any():
        raise ValueError(f"tyre_damping = {c_p[bad].flat[0]:g} N·s/m: must be a finite number ≥ 0 "
                         "(0: the paper's tyre, a spring alone)")
    if vehicle.static_force is not None:
        _check_positive("static_force", vehicle.static_force)


def validate_design(suspension_stiffness, suspension_damping) -> None:
    """Designs: k_s ≥ 0 (0 = no suspension, allowed for sweeps), b_s > 0 wherever k_s > 0."""
    k_s = as_numbers("k_s", suspension_stiffness)
    b_s = as_numbers("b_s", suspension_damping)
    if k_s.size == 0:
        raise ValueError("designs: no designs given; expected at least one")
    for name, arr in (("k_s", k_s), ("b_s", b_s)):
        if not np.isfinite(arr).all():
            raise ValueError(f"{name} = {arr[~np.isfinite(arr)].flat[0]:g}: must be finite")
    if (k_s < 0).any():
        raise ValueError(f"k_s = {k_s[k_s < 0].flat[0]:g} N/m: must be ≥ 0")
    k_s, b_s = np.broadcast_arrays(k_s, b_s)
    bad = (b_s < 0) | ((k_s > 0) & (b_s <= 0))
    if bad.any():
        raise ValueError(
            f"b_s = {b_s[bad].flat[0]:g} N·s/m: must be > 0 (damping ratio ξ_s > 0) "
            "wherever k_s > 0"
        )
