"""ISO 2631-1 W_k: against the standard's Table 3 and an independent state-space solve."""

from __future__ import annotations

import csv
import importlib.resources
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.signal

from _jax_compat import enable_x64
from qcm_jax import weighting


def _read_table() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Band centres (Hz), |W_k| and the half-unit of the last tabulated digit."""
    text = importlib.resources.files("qcm_jax").joinpath("data/iso2631_wk_table.csv").read_text()
    rows = [line for line in text.splitlines() if line and not line.startswith("#")]
    frequency, value, half_unit = [], [], []
    for row in csv.DictReader(rows):
        cell = row["wk_x1000"]
        decimals = len(cell.split(".")[1]) if "." in cell else 0
        frequency.append(float(row["frequency_hz"]))
        value.append(float(cell) / 1000.0)
        half_unit.append(0.5 * 10.0**-decimals / 1000.0)
    return np.array(frequency), np.array(value), np.array(half_unit)


def _brute_force_response(frequency_hz: np.ndarray) -> np.ndarray:
    """C (jωI − A)⁻¹ B + D by one dense solve per frequency."""
    A, B, C, D = weighting.wk_state_space()
    eye = np.eye(A.shape[0])
    return np.array(
        [(C @ np.linalg.solve(2j * np.pi * f * eye - A, B) + D)[0, 0] for f in frequency_hz]
    )


FREQUENCIES_HZ = np.logspace(-2, 4, 241)


def test_table_has_all_one_third_octave_bands() -> None:
    frequency, _, _ = _read_table()
    band_numbers = np.round(10 * np.log10(frequency))
    np.testing.assert_array_equal(band_numbers, np.arange(-10, 27))


def test_magnitude_matches_iso_table_3() -> None:
    # Table 3 gives 3 significant figures at the nominal (rounded) band centres, and the
    # fit is evaluated there: at the exact centres 10^(n/10) the error reaches 2.5 %
    # (160 Hz vs 158.49 Hz on a 2nd-order slope), so the table was computed at the
    # nominal frequencies. Allowed error per band: half a unit of the last printed digit
    # (rounding) plus 0.15 % for the standard's own arithmetic (worst seen: 1.25 Hz,
    # 0.11 %, just over the 0.10 % rounding bound of "484").
    frequency, table, half_unit = _read_table()
    with enable_x64(True):
        computed = np.asarray(weighting.wk_magnitude(jnp.asarray(frequency, jnp.float64)))
    np.testing.assert_array_less(np.abs(computed - table), half_unit + 1.5e-3 * table)
    assert np.max(np.abs(computed / table - 1.0)) < 3e-3


def test_known_values_of_the_sections() -> None:
    # Independent closed forms: |H_h| = |H_l| = 1/√2 at their corners; the upward step
    # goes from (f5/f6)² = 0.5 at DC to 1; W_k has a peak of ≈ 1.05 near 6 Hz.
    with enable_x64(True):
        response = np.asarray(weighting.wk_response(jnp.array([1e-6, 6.3, 1e6])))
    assert abs(response[0]) < 1e-10
    assert abs(abs(response[1]) - 1.054) < 1e-3
    assert abs(response[2]) < 1e-6
    for section, f_hz, expected in [
        (0, weighting.F1_HZ, 1 / math.sqrt(2)),
        (1, weighting.F2_HZ, 1 / math.sqrt(2)),
        (3, 0.0, (weighting.F5_HZ / weighting.F6_HZ) ** 2),
        (3, 1e6, 1.0),
    ]:
        A, B, C, D = weighting.wk_section_state_spaces()[section]
        s = 2j * np.pi * f_hz
        gain = (C @ np.linalg.solve(s * np.eye(2) - A, B) + D)[0, 0]
        assert abs(abs(gain) - expected) < 1e-9


def test_state_space_matches_response_by_solve() -> None:
    with enable_x64(True):
        expected = np.asarray(weighting.wk_response(jnp.asarray(FREQUENCIES_HZ)))
    assert expected.dtype == np.complex128
    actual = _brute_force_response(FREQUENCIES_HZ)
    np.testing.assert_allclose(actual, expected, rtol=1e-9, atol=0.0)


@pytest.mark.filterwarnings("ignore::scipy.signal.BadCoefficients")
def test_state_space_matches_scipy_freqresp() -> None:
    # scipy converts to polynomial form internally (coefficients spanning ~1e13), so it
    # is accurate only to ~1e-8 relative: a cross-check of the realization, not of
    # rounding.
    A, B, C, D = weighting.wk_state_space()
    _, actual = scipy.signal.freqresp((A, B, C, D), w=2 * np.pi * FREQUENCIES_HZ)
    with enable_x64(True):
        expected = np.asarray(weighting.wk_response(jnp.asarray(FREQUENCIES_HZ)))
    np.testing.assert_allclose(actual, expected, rtol=1e-6, atol=0.0)


def test_state_space_is_minimal_stable_and_well_scaled() -> None:
    A, B, C, D = weighting.wk_state_space()
    assert A.shape == (8, 8) and B.shape == (8, 1) and C.shape == (1, 8) and D.shape == (1, 1)
    assert all(m.dtype == np.float64 for m in (A, B, C, D))
    assert D[0, 0] == 0.0
    eigenvalues = np.linalg.eigvals(A)
    assert np.all(eigenvalues.real < 0)
    # Poles at the section frequencies (rad/s), in conjugate pairs.
    expected = 2 * np.pi * np.array([0.4, 0.4, 3.35, 3.35, 12.5, 12.5, 100.0, 100.0])
    np.testing.assert_allclose(np.sort(np.abs(eigenvalues)), expected, rtol=1e-9)
    # PBH test: no eigenvalue is uncontrollable or unobservable.
    for eigenvalue in eigenvalues:
        shifted = A - eigenvalue * np.eye(8)
        assert np.linalg.matrix_rank(np.hstack([shifted, B]), tol=1e-8 * 2000) == 8
        assert np.linalg.matrix_rank(np.vstack([shifted, C]), tol=1e-8 * 2000) == 8
    # Entries O(ω2) = O(628 rad/s), not O(ω2²): the ω-scaled states keep ‖A dt‖ ≈ 1.6
    # at dt = 1 ms.
    assert np.linalg.norm(A, 2) < 2000.0
    assert np.linalg.cond(A) < 2000.0


def test_series_is_product_of_transfer_functions() -> None:
    sections = weighting.wk_section_state_spaces()
    s = 2j * np.pi * 7.0

    def gain(system: weighting.StateSpace) -> complex:
        A, B, C, D = system
        return (C @ np.linalg.solve(s * np.eye(A.shape[0]) - A, B) + D)[0, 0]

    combined = weighting.series(sections[3], sections[0])
    assert combined.A.shape == (4, 4)
    assert abs(gain(combined) - gain(sections[3]) * gain(sections[0])) < 1e-12


def test_float32_close_to_float64_and_finite() -> None:
    frequency = np.concatenate([[0.0], FREQUENCIES_HZ])
    with enable_x64(True):
        reference = np.asarray(weighting.wk_response(jnp.asarray(frequency, jnp.float64)))
    single = weighting.wk_response(jnp.asarray(frequency, jnp.float32))
    assert single.dtype == jnp.complex64
    single = np.asarray(single)
    assert np.all(np.isfinite(single))
    np.testing.assert_allclose(single, reference, rtol=1e-5, atol=1e-30)
    magnitude = weighting.wk_magnitude(jnp.asarray(frequency, jnp.float32))
    assert magnitude.dtype == jnp.float32


def test_jit_vectorized_shape_and_no_recompile() -> None:
    compiled = jax.jit(weighting.wk_magnitude)
    frequency = jnp.asarray(np.logspace(-1, 2, 12).reshape(3, 4), jnp.float32)
    result = compiled(frequency)
    assert result.shape == (3, 4)
    np.testing.assert_allclose(result, weighting.wk_magnitude(frequency), rtol=1e-6)
    compiled(frequency * 2.0)
    assert compiled._cache_size() == 1
    np.testing.assert_allclose(jax.vmap(weighting.wk_magnitude)(frequency), result, rtol=1e-6)


def test_rejects_complex_frequency() -> None:
    with pytest.raises(ValueError, match="frequency_hz"):
        weighting.wk_response(jnp.array([1.0 + 1.0j]))
