"""Property tests of the public simulation API (hypothesis).

What a linear, seeded simulator must satisfy whatever the inputs: finite non-negative RMS for
every physical design; RMS proportional to the road amplitude (eq. 15: A_i ∝ 2^K, so K + ΔK
scales every RMS by exactly 2^ΔK — a closed form, not a stored number); results that depend on a
simulation's own design and seed only, never on its place in the batch; a spectral steady state
that does not depend on the road phases; and a ``ValueError`` (only) for anything unphysical.

Compilation is cached per (scenario, batch shape), so the time-domain properties draw designs and
seeds freely but the scenario from a few fixed variants; the cheap spectral method takes fully
random speed, length and K.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st

from qcm_jax.road import RoadSpec
from qcm_jax.simulate import STATUS_OK, Metrics, Scenario, simulate
from qcm_jax.vehicle import Vehicle, stiffness_damping

SPRUNG_MASS = Vehicle().sprung_mass
RMS_FIELDS = ("acc_rms", "fdyn_rms", "travel_rms")
N_DESIGNS, N_SEEDS = 3, 2  # one batch shape for every time-domain example: one compile each

# ~1.3k and ~0.75k time steps; K = 2 is the paper's road, K = 3.5 the middle of ISO class B.
BASE = Scenario(road=RoadSpec(k=2.0, length=40.0), speed=30.0)
VARIANTS = [BASE, Scenario(road=RoadSpec(k=3.5, length=30.0), speed=40.0)]

PROPS = settings(max_examples=20, deadline=None,
                 suppress_health_check=[HealthCheck.too_slow])

# No suspension (0) or a physical one: a spring of f_ns ~ 1e-11 Hz (k_s ~ 1e-18 N/m) moves the
# car by amounts whose float32 squares are subnormal, which XLA flushes to zero, and flushing is
# not scale-invariant (hypothesis found one: the exact 2^ΔK scaling then fails by 2e-6).
natural_frequency = st.floats(0.0, 10.0, allow_nan=False).map(lambda f: 0.0 if f < 1e-3 else f)
damping_ratio = st.floats(0.05, 1.5, exclude_min=True, allow_nan=False)
road_seed = st.integers(0, 2**31 - 1)


def _designs(fn_hz, damping):
    return stiffness_damping(SPRUNG_MASS, np.asarray(fn_hz, float), np.asarray(damping, float))


# Spectral shapes depend on the harmonic count floor(n_max·L) only: a few counts, any length.
lengths = st.builds(lambda base, extra: base + extra, st.sampled_from([30.0, 45.0, 60.0]),
                    st.floats(0.0, 0.24))
VALID_K, VALID_B = stiffness_damping(SPRUNG_MASS, np.array([1.0, 2.0, 0.0]),
                                     np.array([0.3, 0.5, 0.2]))


designs = st.tuples(
    st.lists(natural_frequency, min_size=N_DESIGNS, max_size=N_DESIGNS),
    st.lists(damping_ratio, min_size=N_DESIGNS, max_size=N_DESIGNS),
)
seed_pairs = st.lists(road_seed, min_size=N_SEEDS, max_size=N_SEEDS, unique=True)


def _check_physical(m: Metrics, shape) -> None:
    for name in Metrics._fields:
        assert np.shape(getattr(m, name)) == shape, name
    assert (np.asarray(m.status) == STATUS_OK).all()
    for name in RMS_FIELDS:
        v = np.asarray(getattr(m, name))
        assert np.isfinite(v).all() and (v >= 0).all(), name


@pytest.mark.parametrize("method", ["time", "spectral"])
def test_metrics_fields_are_numpy_arrays(method):
    """``simulate`` documents "Metrics of numpy arrays" for both methods."""
    m = simulate(BASE, VALID_K, VALID_B, [0, 1], method=method)
    for name in Metrics._fields:
        field = getattr(m, name)
        assert isinstance(field, np.ndarray), f"{method}: {name} is a {type(field).__name__}"


# ---------------------------------------------------------------------------------------------
# Valid inputs: finite, non-negative, status ok
# ---------------------------------------------------------------------------------------------


@PROPS
@given(design=designs, seeds=seed_pairs, variant=st.sampled_from(range(len(VARIANTS))))
def test_time_domain_valid_inputs_give_finite_non_negative_rms(design, seeds, variant):
    k_s, b_s = _designs(*design)
    m = simulate(VARIANTS[variant], k_s, b_s, seeds)
    _check_physical(m, (N_SEEDS, N_DESIGNS))
    # Independent bounds: a maximum is at least the RMS of the same samples; a fraction is one.
    assert (m.fdyn_max >= m.fdyn_rms * (1 - 1e-6)).all()
    assert ((m.liftoff_fraction >= 0) & (m.liftoff_fraction <= 1)).all()


@settings(max_examples=25, deadline=None)
@given(design=designs, seeds=seed_pairs,
       speed=st.floats(20.0, 40.0), length=lengths, road_k=st.floats(-2.0, 6.0))
def test_spectral_valid_inputs_give_finite_non_negative_rms(design, seeds, speed, length,
                                                            road_k):
    fn, _ = design
    assume(min(fn) > 0)  # an undamped car (f_ns = 0) has no periodic steady state to report
    k_s, b_s = _designs(*design)
    scenario = Scenario(road=RoadSpec(k=road_k, length=length), speed=speed)
    m = simulate(scenario, k_s, b_s, seeds, method="spectral")
    _check_physical(m, (N_SEEDS, N_DESIGNS))


# ---------------------------------------------------------------------------------------------
# Linearity: RMS ∝ road amplitude ∝ 2^K (eq. 15)
# ---------------------------------------------------------------------------------------------


@PROPS
@given(design=designs, seeds=seed_pairs, delta_k=st.sampled_from([1.0, 0.5]))
@example(design=([0.0, 0.0, 1e-3], [1.0, 1.0, 0.05]), seeds=[0, 1], delta_k=1.0)  # weakest
def test_time_domain_rms_scales_with_road_amplitude(design, seeds, delta_k):
    k_s, b_s = _designs(*design)
    rougher = BASE._replace(road=BASE.road._replace(k=BASE.road.k + delta_k))
    m1 = simulate(BASE, k_s, b_s, seeds)
    m2 = simulate(rougher, k_s, b_s, seeds)
    factor = 2.0**delta_k  # K + 1 doubles every A_i, K + 0.5 multiplies them by √2
    # float32: scaling by a power of two is exact, by √2 it rounds once per sample.
    rtol = 1e-6 if delta_k == 1.0 else 2e-5
    for name in RMS_FIELDS + ("fdyn_max",):
        np.testing.assert_allclose(getattr(m2, name), factor * getattr(m1, name), rtol=rtol,
                                   atol=0, err_msg=name)


@settings(max_examples=20, deadline=None)
@given(design=designs, speed=st.floats(20.0, 40.0), length=lengths,
       road_k=st.floats(-2.0, 5.0), delta_k=st.floats(-2.0, 2.0))
def test_spectral_rms_scales_with_road_amplitude(design, speed, length, road_k, delta_k):
    assume(min(design[0]) > 0)
    k_s, b_s = _designs(*design)
    scenario = Scenario(road=RoadSpec(k=road_k, length=length), speed=speed)
    rougher = scenario._replace(road=scenario.road._replace(k=road_k + delta_k))
    m1 = simulate(scenario, k_s, b_s, [0, 1], method="spectral", dtype=np.float64)
    m2 = simulate(rougher, k_s, b_s, [0, 1], method="spectral", dtype=np.float64)
    for name in RMS_FIELDS:
        # atol: a design as soft as f_ns = 1e-150 Hz has RMS ~1e-150, computed in subnormals
        np.testing.assert_allclose(getattr(m2, name), 2.0**delta_k * getattr(m1, name),
                                   rtol=1e-12, atol=1e-100, err_msg=name)


# ---------------------------------------------------------------------------------------------
# A simulation depends on its own design and seed only
# ---------------------------------------------------------------------------------------------


def _assert_identical(a: Metrics, b: Metrics) -> None:
    for name in Metrics._fields:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


@PROPS
@given(design=designs, seeds=seed_pairs, order=st.permutations(range(N_DESIGNS)),
       method=st.sampled_from(["time", "spectral"]))
def test_permuting_designs_permutes_results_bit_identically(design, seeds, order, method):
    k_s, b_s = _designs(*design)
    if method == "spectral":
        assume(min(design[0]) > 0)
    order = np.asarray(order)
    m = simulate(BASE, k_s, b_s, seeds, method=method)
    mp = simulate(BASE, k_s[order], b_s[order], seeds, method=method)
    _assert_identical(mp, Metrics(*(np.asarray(f)[:, order] for f in m)))


@PROPS
@given(design=designs, seeds=seed_pairs)
def test_permuting_seeds_permutes_results_bit_identically(design, seeds):
    k_s, b_s = _designs(*design)
    m = simulate(BASE, k_s, b_s, seeds)
    mr = simulate(BASE, k_s, b_s, seeds[::-1])
    _assert_identical(mr, Metrics(*(f[::-1] for f in m)))
    # Each row is the seed's own road: the distinct seeds give distinct roads (and results).
    assert not np.array_equal(m.fdyn_rms[0], m.fdyn_rms[1])


@settings(max_examples=20, deadline=None)
@given(design=designs, seeds_a=seed_pairs, seeds_b=seed_pairs,
       speed=st.floats(20.0, 40.0), length=lengths)
def test_spectral_values_do_not_depend_on_the_seed(design, seeds_a, seeds_b, speed, length):
    assume(min(design[0]) > 0)
    k_s, b_s = _designs(*design)
    scenario = Scenario(road=RoadSpec(length=length), speed=speed)
    ma = simulate(scenario, k_s, b_s, seeds_a, method="spectral")
    mb = simulate(scenario, k_s, b_s, seeds_b, method="spectral")
    for name in RMS_FIELDS:
        a, b = np.asarray(getattr(ma, name)), np.asarray(getattr(mb, name))
        np.testing.assert_array_equal(a, b, err_msg=name)
        np.testing.assert_array_equal(a[0], a[1], err_msg=name)


# ---------------------------------------------------------------------------------------------
# Invalid inputs: ValueError, raised before anything is traced, and nothing else
# ---------------------------------------------------------------------------------------------

not_positive = st.one_of(
    st.floats(max_value=0.0, allow_nan=False),  # negative, -0.0, 0.0, -inf
    st.sampled_from([math.nan, math.inf, -math.inf, 0.0]),
)


def _raises_value_error(scenario=BASE, k_s=VALID_K, b_s=VALID_B, seeds=(0, 1), **kw):
    with pytest.raises(ValueError):
        simulate(scenario, k_s, b_s, seeds, **kw)


@settings(max_examples=25, deadline=None)
@given(field=st.sampled_from(["sprung_mass", "unsprung_mass", "tyre_stiffness"]),
       value=not_positive, method=st.sampled_from(["time", "spectral"]))
def test_unphysical_vehicle_raises_value_error(field, value, method):
    vehicle = Vehicle()._replace(**{field: value})
    _raises_value_error(BASE._replace(vehicle=vehicle), method=method)


@settings(max_examples=25, deadline=None)
@given(field=st.sampled_from(["speed", "dt", "length"]), value=not_positive,
       method=st.sampled_from(["time", "spectral"]))
def test_unphysical_scenario_raises_value_error(field, value, method):
    if field == "length":
        scenario = BASE._replace(road=BASE.road._replace(length=value))
    else:
        scenario = BASE._replace(**{field: value})
    _raises_value_error(scenario, method=method)


@settings(max_examples=20, deadline=None)
@given(fn=st.floats(0.1, 10.0),
       xi=st.one_of(st.floats(max_value=0.0, allow_nan=False), st.just(math.nan)),
       method=st.sampled_from(["time", "spectral"]))
def test_non_positive_damping_ratio_raises_value_error(fn, xi, method):
    k_s, b_s = stiffness_damping(SPRUNG_MASS, np.array([1.0, fn]), np.array([0.3, xi]))
    _raises_value_error(k_s=k_s, b_s=b_s, method=method)


@settings(max_examples=20, deadline=None)
@given(k_s=st.one_of(st.floats(max_value=-1e-300, allow_nan=False), st.just(-math.inf)),
       method=st.sampled_from(["time", "spectral"]))
def test_negative_stiffness_raises_value_error(k_s, method):
    _raises_value_error(k_s=np.array([1e4, k_s]), b_s=np.array([600.0, 600.0]), method=method)


bad_seeds = st.one_of(
    st.integers(max_value=-1),
    st.integers(min_value=2**32),
    st.floats(allow_nan=True, allow_infinity=True).filter(lambda x: not float(x).is_integer()),
    st.floats(0, 2**31).map(lambda x: float(math.floor(x))),  # integral but a float: ambiguous
)


@settings(max_examples=25, deadline=None)
@given(bad=bad_seeds, position=st.integers(0, 1), method=st.sampled_from(["time", "spectral"]))
def test_bad_seeds_raise_value_error(bad, position, method):
    seeds = [3, 4]
    seeds[position] = bad
    _raises_value_error(seeds=seeds, method=method)
