"""Design studies: any design variables, objectives and constraints from any metric, load cases.

The references are outside the project: the quarter car's closed-form comfort optimum under a
white road velocity (ISO 8608 with w = 2) and scipy's Lyapunov solution for road holding, a
brute-force dominance check, moocore's hypervolume, and :func:`qcm_jax.simulate` called once
per load case.
"""

from __future__ import annotations

import csv
import math

import jax
import numpy as np
import pytest
import scipy.linalg
import scipy.optimize

import qcm_jax as q
from _jax_compat import unregister_duration_listener
from qcm_jax import cases, cli, design, optimize as opt, study

SHORT = q.Scenario(road=q.RoadSpec(length=40.0))


def _lyapunov_variances(c, m_s=250.0, m_u=40.0, k_t=2e5, k_s=16000.0):
    """(var z̈_s, var F_dyn) per unit white road-velocity intensity, by scipy (not the project).
    States: travel, ż_s, tyre deflection, ż_u; input: road velocity."""
    a = np.array([[0, 1, 0, -1], [-k_s / m_s, -c / m_s, 0, c / m_s], [0, 0, 0, 1],
                  [k_s / m_u, c / m_u, -k_t / m_u, -c / m_u]])
    e = np.array([[0.0], [0.0], [-1.0], [0.0]])
    p = scipy.linalg.solve_continuous_lyapunov(a, -e @ e.T)
    c_acc, c_f = a[1:2], np.array([[0.0, 0.0, k_t, 0.0]])
    return (c_acc @ p @ c_acc.T).item(), (c_f @ p @ c_f.T).item()


def test_damper_front_ends_at_the_textbook_optima():
    # k_s fixed, b_s varied: the front runs from the comfort optimum to the road-holding one.
    # Under a white road velocity (w = 2) the comfort optimum is b = k_s √((m_s + m_u)/k_t)
    # (Gobbi & Mastinu 2001); the road-holding one is found from scipy's Lyapunov solution.
    k_s = 16000.0
    b_comfort = k_s * math.sqrt((250.0 + 40.0) / 2e5)
    b_grip = scipy.optimize.minimize_scalar(lambda c: _lyapunov_variances(c)[1],
                                            bounds=(100, 10000), method="bounded").x
    b_check = scipy.optimize.minimize_scalar(lambda c: _lyapunov_variances(c)[0],
                                             bounds=(100, 10000), method="bounded").x
    assert b_check == pytest.approx(b_comfort, rel=1e-3)  # the closed form is the Lyapunov's
    problem = opt.DesignProblem(
        space=design.DesignSpace(variables=(("bs", 100.0, 5000.0),), fixed=(("ks", k_s),)),
        method="spectral")
    result = opt.optimize(problem, [0], pop_size=24, n_generations=40)
    b = np.asarray(result.x, np.float64)[:, 0]
    f = np.asarray(result.f, np.float64)
    assert b[np.argmin(f[:, 0])] == pytest.approx(b_comfort, rel=0.03)
    assert b[np.argmin(f[:, 1])] == pytest.approx(b_grip, rel=0.03)
    # and the front is the whole interval between them
    assert b.min() == pytest.approx(b_comfort, rel=0.03)
    assert b.max() == pytest.approx(b_grip, rel=0.03)


def _brute_nondominated(f):
    f = np.asarray(f)
    le = (f[None, :, :] <= f[:, None, :]).all(-1)
    lt = (f[None, :, :] < f[:, None, :]).any(-1)
    return ~(le & lt).any(1)


def test_nondominated_equals_brute_force_in_two_and_three_objectives():
    rng = np.random.default_rng(3)
    for m in (2, 3):
        f = rng.integers(0, 12, size=(1500, m)).astype(float)  # many ties and duplicates
        f[::97] = np.nan
        expected = _brute_nondominated(np.nan_to_num(f, nan=1e9)) & np.isfinite(f).all(1)
        np.testing.assert_array_equal(opt.nondominated(f), expected)


def test_hypervolume_equals_moocore():
    moocore = pytest.importorskip("moocore")
    rng = np.random.default_rng(4)
    for m in (2, 3):
        f = rng.random((300, m))
        f = f[opt.nondominated(f)]
        ref = np.full(m, 1.1)
        assert study.hypervolume(f, ref) == pytest.approx(float(moocore.hypervolume(f, ref=ref)),
                                                          rel=1e-12)
    assert study.hypervolume(np.array([[2.0, 0.5, 0.5]]), np.ones(3)) == 0.0


def test_three_objective_front_with_a_travel_constraint():
    # Comfort, road holding and rattle space, the peak travel limited: every point feasible,
    # mutually non-dominated, and the front's hypervolume close to a dense grid's.
    problem = opt.DesignProblem(
        scenario=SHORT, objectives=("acc_rms", "fdyn_rms", "travel_max"),
        constraints=(("travel_max", "<=", 0.012),))
    result = opt.optimize(problem, [0], pop_size=60, n_generations=40)
    x = np.asarray(result.x, np.float64)
    f, _, stats, _ = study.evaluate_front(problem, [0], x)
    assert opt.feasible(problem, x, stats).all()
    assert (stats["travel_max"] <= 0.012).all()
    assert opt.nondominated(f).all()
    _, grid_f, _ = study.grid_front(problem, [0], 30, 30)
    assert len(grid_f) > 10
    ref = grid_f.max(axis=0) * 1.1
    assert study.hypervolume(f, ref) >= 0.97 * study.hypervolume(grid_f, ref)


@pytest.mark.parametrize("statistic", [pytest.param("mean", marks=pytest.mark.slow),
                                       pytest.param("quantile", marks=pytest.mark.slow), "max"])
def test_load_case_objective_equals_simulate_at_each_case(statistic):
    load = (("sprung_mass", (250.0, 330.0)), ("road_k", (2.0, 3.0)), ("speed", (30.0, 24.0)))
    problem = opt.DesignProblem(
        scenario=SHORT, objectives=("acc_rms", "fdyn_rms", "travel_max"), cases=load,
        n_seeds=2, statistic=statistic, quantile=0.75,
        constraints=(("liftoff_fraction", "<=", 0.0), ("fdyn_rms", ">=", 10.0)))
    x = np.array([[1.0, 0.2], [1.7, 0.45], [3.2, 0.8]])
    objective, constraints = opt.make_objective(problem)
    data = opt.objective_args(problem, [5, 6])
    both = jax.jit(lambda x, data: (objective(x, data), constraints(x, data)))  # one compile
    got, got_g = (np.asarray(v, np.float64) for v in both(x.astype(np.float32), data))
    # The same hardware, simulated case by case: f_ns and ξ_s are hardware at the nominal mass.
    k_s, b_s = q.stiffness_damping(250.0, x[:, 0], x[:, 1])
    per_case = []
    for case in cases.case_grid(load):
        sc = cases.case_scenario(SHORT, case)
        per_case.append(q.simulate(sc, k_s, b_s, [5, 6]))
    reduce = {"mean": np.mean, "max": np.max,
              "quantile": lambda v, axis: np.quantile(v, 0.75, axis=axis)}[statistic]

    def stat(name):
        values = np.concatenate([np.asarray(getattr(m, name), np.float64) for m in per_case])
        return reduce(values, axis=0)  # over the 8 cases × 2 roads

    expected = np.stack([stat(n) for n in problem.objectives], -1)
    np.testing.assert_allclose(got, expected, rtol=1e-3)
    np.testing.assert_allclose(got_g[:, 0], stat("liftoff_fraction"), atol=1e-6)
    np.testing.assert_allclose(got_g[:, 1], 10.0 - stat("fdyn_rms"), rtol=1e-3)


def test_load_cases_cost_simulations_not_compilations():
    compiles = []

    def listener(event, duration, **_):
        if event == "/jax/core/compile/backend_compile_duration":
            compiles.append(duration)

    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        counts = []
        x = np.array([[1.0, 0.2], [1.5, 0.3]], np.float32)
        for masses in ((250.0,), (250.0, 280.0, 310.0, 340.0)):
            problem = opt.DesignProblem(scenario=SHORT, cases=(("sprung_mass", masses),))
            objective, _ = opt.make_objective(problem)
            data = opt.objective_args(problem, [0])
            before = len(compiles)
            jax.block_until_ready(jax.jit(objective)(x, data))
            counts.append(len(compiles) - before)
    finally:
        unregister_duration_listener(listener)
    assert counts[0] == counts[1] == 1  # one program for the objective, whatever the cases


def test_a_new_vehicle_or_road_compiles_no_new_objective():
    # The objective's numbers are data: a heavier car, a rougher road and a new tyre share the
    # first problem's functions and compiled program (a new dt or speed changes the number of
    # samples, so the roads' shape: that does compile).
    compiles = []

    def listener(event, duration, **_):
        if event == "/jax/core/compile/backend_compile_duration":
            compiles.append(duration)

    base = opt.DesignProblem(scenario=SHORT, constraints=(("travel_max", "<=", 0.02),))
    other = base._replace(scenario=SHORT._replace(
        vehicle=q.Vehicle(sprung_mass=330.0, tyre_stiffness=180000.0),
        road=SHORT.road._replace(k=3.0)))
    objective, constraints = opt.make_objective(base)
    assert opt.make_objective(other) == (objective, constraints)
    jitted = jax.jit(lambda x, data: (objective(x, data), constraints(x, data)))
    x = np.array([[1.2, 0.3], [2.5, 0.5]], np.float32)
    jax.block_until_ready(jitted(x, opt.objective_args(base, [0])))
    data = opt.objective_args(other, [0])
    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        got_f, got_g = jitted(x, data)
    finally:
        unregister_duration_listener(listener)
    assert not compiles
    k_s, b_s = q.stiffness_damping(330.0, x[:, 0].astype(np.float64), x[:, 1].astype(np.float64))
    m = q.simulate(other.scenario, k_s, b_s, [0])
    np.testing.assert_allclose(np.asarray(got_f), np.stack([m.acc_rms[0], m.fdyn_rms[0]], -1),
                               rtol=1e-5)
    np.testing.assert_allclose(np.asarray(got_g)[:, 0], np.asarray(m.travel_max[0]) - 0.02,
                               rtol=1e-4, atol=1e-7)


def test_hardware_of_each_spelling():
    x = np.array([[1.5, 0.3, 280.0]])
    space = design.DesignSpace(variables=(("fn", 1, 4), ("xi", 0.1, 0.9),
                                          ("sprung_mass", 200, 400)))
    vehicle = design.vehicle_of(space, x, q.Vehicle())
    k, b = design.hardware(space, x, vehicle.sprung_mass)
    assert k[0] == pytest.approx(280.0 * (2 * math.pi * 1.5) ** 2)
    assert b[0] == pytest.approx(2 * 0.3 * math.sqrt(280.0 * k[0]))
    damper = design.space({"bs": (100, 5000)}, {"ks": 16000})
    assert damper == design.DesignSpace(variables=(("bs", 100.0, 5000.0),),
                                        fixed=(("ks", 16000.0),))
    k, b = design.hardware(damper, np.array([[700.0]]), 250.0)
    assert (k[0], b[0]) == (16000.0, 700.0)
    ratio = design.DesignSpace(variables=(("ks", 1e3, 1e5),), fixed=(("xi", 0.25),))
    k, b = design.hardware(ratio, np.array([[20000.0]]), 250.0)
    assert b[0] == pytest.approx(2 * 0.25 * math.sqrt(250.0 * 20000.0))


@pytest.mark.parametrize("text, message", [
    ("bs=1:", "NAME=LO:HI"), ("mass=1:2", "sprung_mass"), ("fn=2:1", "below"),
])
def test_vary_errors_name_the_variable(text, message):
    with pytest.raises(ValueError, match=message):
        space = design.DesignSpace(variables=(design.parse_vary(text),), fixed=(("xi", 0.2),))
        design.validate_space(space)


def test_optimize_cli_varies_a_vehicle_parameter(tmp_path):
    out = tmp_path / "mass"
    code = cli.main(["optimize", "--length", "30", "--pop", "8", "--generations", "2",
                     "--vary", "fn=1:2", "xi=0.2:0.5", "sprung_mass=200:300", "--no-grid",
                     "--no-polish", "--no-figures", "--quiet", "--out", str(out)])
    assert code == 0
    rows = list(csv.DictReader(open(out / "pareto.csv")))
    assert rows and {"f_ns", "xi", "k_s", "b_s", "sprung_mass", "acc_rms"} <= set(rows[0])
    for row in rows:  # each design's hardware at its own mass
        m, fn, k = float(row["sprung_mass"]), float(row["f_ns"]), float(row["k_s"])
        assert 200 <= m <= 300
        assert k == pytest.approx(m * (2 * math.pi * fn) ** 2, rel=1e-6)
