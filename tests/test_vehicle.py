import numpy as np
import pytest

from qcm_jax.vehicle import (
    PAPER_VEHICLE,
    Vehicle,
    frequency_ratio,
    mode_frequencies_hz,
    state_space,
    stiffness_damping,
    power_gains,
    transfer_functions,
    validate_design,
    validate_vehicle,
)


def test_eq14_round_trip():
    fn = np.linspace(0.2, 10, 37)
    xi = np.linspace(0.05, 0.95, 37)
    k, b = stiffness_damping(250.0, fn, xi)
    fn2, xi2 = frequency_ratio(250.0, k, b)
    np.testing.assert_allclose(fn2, fn, rtol=1e-13)
    np.testing.assert_allclose(xi2, xi, rtol=1e-13)


def test_eq14_against_paper_table5():
    # Table 5 row 10: f = 1.00 Hz, ξ = 0.20 → k_s = 9900 N/m (paper rounds f), b_s = 623 N·s/m.
    fn, xi = frequency_ratio(250.0, 9900.0, 623.0)
    assert fn == pytest.approx(1.0, abs=0.005)
    assert xi == pytest.approx(0.20, abs=0.005)
    k, b = stiffness_damping(250.0, 1.0, 0.2)
    assert k == pytest.approx(250 * (2 * np.pi) ** 2)
    assert b == pytest.approx(2 * 0.2 * np.sqrt(250 * k))


def test_state_space_is_eqs_8_9():
    # Independent check: evaluate eqs. 8–9 directly at a random state.
    rng = np.random.default_rng(0)
    k_s, b_s = 12_000.0, 900.0
    m_s, m_p, k_p = 250.0, 40.0, 200_000.0
    A, B, C, D = state_space(PAPER_VEHICLE, np.array(k_s), np.array(b_s), xp=np)
    x = rng.normal(size=4)
    h = rng.normal()
    zp, vp, zs, vs = x
    acc_s = (k_s * (zp - zs) + b_s * (vp - vs)) / m_s
    acc_p = (k_p * (h - zp) - k_s * (zp - zs) - b_s * (vp - vs)) / m_p
    np.testing.assert_allclose(A @ x + B[:, 0] * h, [vp, acc_p, vs, acc_s], rtol=1e-12)
    np.testing.assert_allclose(C @ x + D[:, 0] * h, [acc_s, k_p * (h - zp), zs - zp], rtol=1e-12)


def test_transfer_functions_equal_resolvent():
    k_s = np.array([0.0, 5_000.0, 40_000.0])
    b_s = np.array([0.0, 300.0, 4_000.0])
    A, B, C, D = state_space(PAPER_VEHICLE, k_s, b_s, xp=np)
    for f in (0.05, 1.0, 11.3, 120.0):
        s = 2j * np.pi * f
        H = np.linalg.solve(s * np.eye(4) - A, B)  # (3 designs, 4, 1)
        ref = (C @ H + D)[..., 0]
        got = np.stack(transfer_functions(PAPER_VEHICLE, k_s, b_s, s), -1)
        np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-12)


def test_power_gains_are_squared_magnitudes_of_the_resolvent():
    k_s = np.array([0.0, 5_000.0, 40_000.0, 300_000.0])
    b_s = np.array([0.0, 300.0, 4_000.0, 100.0])
    A, B, C, D = state_space(PAPER_VEHICLE, k_s, b_s, xp=np)
    for f in (0.05, 1.0, 11.3, 120.0):
        H = np.linalg.solve(2j * np.pi * f * np.eye(4) - A, B)
        ref = np.abs((C @ H + D)[..., 0]) ** 2
        got = np.stack(power_gains(PAPER_VEHICLE, k_s, b_s, 2 * np.pi * f), -1)
        np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-14)


def test_modes_are_eigenvalues_of_undamped_system():
    k_s = np.array([2_000.0, 9_870.0, 300_000.0])
    f = mode_frequencies_hz(PAPER_VEHICLE, k_s)
    for i, k in enumerate(k_s):
        A, *_ = state_space(PAPER_VEHICLE, np.array(k), np.array(0.0), xp=np)
        ev = np.sort(np.abs(np.linalg.eigvals(A)))[::2] / (2 * np.pi)
        np.testing.assert_allclose(f[i], ev, rtol=1e-10)


@pytest.mark.parametrize(
    "field, value", [("sprung_mass", 0.0), ("unsprung_mass", -1.0), ("tyre_stiffness", np.nan),
                     ("g", np.inf), ("static_force", -5.0)]
)
def test_bad_vehicle(field, value):
    with pytest.raises(ValueError, match=field):
        validate_vehicle(Vehicle()._replace(**{field: value}))


def test_bad_designs():
    with pytest.raises(ValueError, match="k_s"):
        validate_design([-1.0], [100.0])
    with pytest.raises(ValueError, match="b_s"):
        validate_design([1000.0], [0.0])
    with pytest.raises(ValueError, match="b_s"):
        validate_design([1000.0], [np.nan])
    validate_design([0.0], [0.0])  # no suspension at all: allowed (f_ns = 0 in sweeps)


def test_frequency_responses_are_the_resolvent_and_the_undamped_modes():
    # The response figure's data: |C (sI − A)⁻¹ B + D| of each design on the whole axis, W_k
    # (its own state-space realization) applied to the acceleration when asked, and the modes.
    from qcm_jax.spectral import RESPONSE_FREQUENCIES_HZ, frequency_responses
    from qcm_jax.weighting import wk_state_space

    k_s, b_s = np.array([5_000.0, 40_000.0]), np.array([300.0, 4_000.0])
    f = np.array([0.1, 1.0, 4.7, 11.3, 100.0])
    plain = frequency_responses(PAPER_VEHICLE, k_s, b_s, f)
    weighted = frequency_responses(PAPER_VEHICLE, k_s, b_s, f, weighted=True)
    A, B, C, D = state_space(PAPER_VEHICLE, k_s, b_s, xp=np)
    s = 2j * np.pi * f[:, None, None, None]
    ref = np.abs((C @ np.linalg.solve(s * np.eye(4) - A, B) + D)[..., 0])  # (freq, design, 3)
    W = wk_state_space()
    eye = np.eye(W.A.shape[0])
    wk = np.abs([(W.C @ np.linalg.solve(2j * np.pi * x * eye - W.A, W.B) + W.D)[0, 0] for x in f])
    np.testing.assert_allclose(plain.acc, ref[..., 0].T, rtol=1e-10)
    np.testing.assert_allclose(plain.fdyn, ref[..., 1].T, rtol=1e-10)
    np.testing.assert_allclose(weighted.acc, ref[..., 0].T * wk, rtol=1e-5)  # W_k in float32
    np.testing.assert_array_equal(weighted.fdyn, plain.fdyn)
    np.testing.assert_array_equal(plain.frequency_hz, f)
    for i, k in enumerate(k_s):
        A0, *_ = state_space(PAPER_VEHICLE, np.array(k), np.array(0.0), xp=np)
        ev = np.sort(np.abs(np.linalg.eigvals(A0)))[::2] / (2 * np.pi)
        np.testing.assert_allclose(plain.modes_hz[i], ev, rtol=1e-10)
    assert frequency_responses(PAPER_VEHICLE, k_s, b_s).acc.shape == (2,
                                                                       RESPONSE_FREQUENCIES_HZ.size)
