"""What a run costs besides its simulations: programs shared instead of compiled again.

Compilations are counted with ``jax.monitoring`` (one ``backend_compile_duration`` event per
XLA compilation, a persistent-cache read included), the numbers checked against independent
references (simulate, scipy-free: the driver's own programs are tested against lsim elsewhere).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import monitoring

from qcm_jax import optimize as opt
from qcm_jax.road import RoadSpec
from qcm_jax.simulate import Scenario, simulate
from qcm_jax.vehicle import stiffness_damping

_COMPILES = []
monitoring.register_event_duration_secs_listener(
    lambda name, secs, **kw: _COMPILES.append(secs)
    if name == "/jax/core/compile/backend_compile_duration" else None)

SHORT = Scenario(road=RoadSpec(length=30.0))
X = np.array([[1.3, 0.25], [2.2, 0.6], [3.7, 0.11]], np.float32)


def test_one_road_problem_runs_in_the_program_of_more_roads():
    # The paper's one-road front in the robust problem's compiled objective: its road in every
    # row, the statistics over the first (a flag in the data, so no new program), and the
    # numbers are simulate's on that one road.
    main = opt.DesignProblem(scenario=SHORT, n_seeds=3)
    objective, _ = opt.make_objective(main)
    jitted = jax.jit(objective)
    robust = np.asarray(jitted(jnp.asarray(X), opt.objective_args(main, [4, 5, 6])))
    before = len(_COMPILES)
    padded = np.asarray(jitted(jnp.asarray(X), opt.objective_args(
        main, [5, 5, 5], first_road_only=True)))
    assert len(_COMPILES) == before  # the flag and the roads are data
    k_s, b_s = stiffness_damping(250.0, X[:, 0].astype(np.float64), X[:, 1].astype(np.float64))
    one = simulate(SHORT, k_s, b_s, [5], dtype=jnp.float64)
    # float32 objective against float64 simulations: rounding only
    np.testing.assert_allclose(padded[:, 0], one.acc_rms[0], rtol=2e-5)
    np.testing.assert_allclose(padded[:, 1], one.fdyn_rms[0], rtol=2e-5)
    three = simulate(SHORT, k_s, b_s, [4, 5, 6], dtype=jnp.float64)
    np.testing.assert_allclose(robust[:, 0], three.acc_rms.mean(0), rtol=2e-5)
    assert not np.allclose(robust[:, 0], padded[:, 0], rtol=1e-3)  # the flag matters


@pytest.mark.slow  # one NSGA-II compilation (~10 s on 2 cores)
def test_study_compiles_nsga2_once_for_both_fronts():
    # optimize with several roads also runs the paper's one-road problem (for Fig. 8): in the
    # same compiled generation, and it gives the front its own program gives, up to rounding.
    from qcm_jax.nsga2._algorithm import _run_chunk

    main = opt.DesignProblem(scenario=SHORT._replace(speed=29.0), n_seeds=2)
    one = main._replace(n_seeds=1)
    before = _run_chunk._cache_size()
    opt.optimize(main, [0, 1], pop_size=8, n_generations=3)
    shared = opt.optimize(one, [0], pop_size=8, n_generations=3, layout=2)
    assert _run_chunk._cache_size() == before + 1
    own = opt.optimize(one, [0], pop_size=8, n_generations=3)
    np.testing.assert_allclose(shared.state.f, own.state.f, rtol=1e-5)


def test_small_evaluations_share_chunk_shapes():
    # The studies' small evaluations (one road or eight, 21 to 800 designs) fall on a handful
    # of chunk shapes (each shape is one compilation of the kernel's program).
    from qcm_jax.simulate import LANES, MIN_ROWS, _plan

    shapes = {(p.lanes, p.rows) for p in (_plan(r, d, 32768, LANES, 8448) for r, d in
                                          ((1, 100), (8, 21), (1, 200), (8, 32)))}
    assert shapes == {(256, MIN_ROWS)}
    assert _plan(8, 100, 32768, LANES, 8448)[:2] == _plan(1, 1000, 32768, LANES, 8448)[:2]


def test_one_to_eight_roads_share_a_program():
    from qcm_jax.road import _programs_held, road_samples

    road = SHORT.road
    eight = np.asarray(road_samples(road, np.arange(8), 30.0, 0.001))
    before = _programs_held()
    for n in (1, 3, 8):
        np.testing.assert_array_equal(np.asarray(road_samples(road, np.arange(n), 30.0, 0.001)),
                                      eight[:n])  # a road never depends on its batch
    assert _programs_held() == before


def test_describing_roads_and_simulating_them_share_one_road_program():
    # `road` and `reproduce` describe the roads they drive: the closed period goes through the
    # simulation's own road program and buffer (the layout is data), so the pair compiles one,
    # and the descriptors' heights are road_samples' to the bit.
    from qcm_jax import descriptors
    from qcm_jax.road import _programs_held, road_samples

    sc = SHORT._replace(transient="include", speed=27.0)
    k_s, b_s = stiffness_damping(250.0, np.array([1.2, 2.0]), np.array([0.3, 0.5]))
    (described,) = descriptors.road_sets(sc, np.arange(5))
    before = _programs_held()
    simulate(sc, k_s, b_s, np.arange(5))
    assert _programs_held() == before
    np.testing.assert_array_equal(
        described.heights, np.asarray(road_samples(sc.road, np.arange(5), sc.speed, sc.dt)))


def test_polish_takes_new_gradients_only_where_designs_moved(monkeypatch):
    # After the first round only the designs that moved need a gradient (one that found no
    # dominating step would repeat its round): the same front as six single rounds over every
    # design, from fewer simulations, all in blocks of one shape (one compiled kernel).
    problem = opt.DesignProblem(scenario=SHORT, n_seeds=2, dtype="float64")
    seeds = [0, 1]
    shapes = []
    evaluate = opt.evaluate_points

    def counted(problem, seeds, x):
        shapes.append(np.shape(x))
        return evaluate(problem, seeds, x)

    monkeypatch.setattr(opt, "evaluate_points", counted)
    x = np.stack([np.linspace(1.2, 3.5, 20), np.linspace(0.5, 0.2, 20)], -1)
    stats = opt.point_statistics(problem, evaluate(problem, seeds, x))
    f = np.stack([stats[k] for k in problem.objectives], -1)
    x6, f6, moved6 = opt.pareto_polish(problem, seeds, x, f, rounds=6)
    calls = len(shapes)
    x1, f1, moved1 = x, f, np.zeros(len(x), bool)
    for _ in range(6):
        x1, f1, moved = opt.pareto_polish(problem, seeds, x1, f1, rounds=1)
        moved1 |= moved
    assert moved6.any()
    np.testing.assert_array_equal(x6, x1)
    np.testing.assert_array_equal(f6, f1)
    np.testing.assert_array_equal(moved6, moved1)
    assert calls < len(shapes) - calls  # fewer calls than six full rounds
    assert set(shapes) == {(opt.POLISH_BLOCK, 2)}


def test_polish_gradients_are_the_derivatives():
    # The polish's central differences against JAX's forward mode of the same objective (the
    # spectral method: exact, cheap to differentiate), inside the box and at its bounds, where
    # the difference is one-sided (first order in its width, so a looser tolerance: the gradient
    # only chooses a direction).
    problem = opt.DesignProblem(scenario=SHORT, n_seeds=2, dtype="float64", method="spectral")
    seeds = [0, 1]
    lo, hi = problem.space.lower, problem.space.upper
    u = np.array([[0.3, 0.2], [0.7, 0.6], [0.0, 0.1], [0.5, 1.0]])
    got = opt._log_gradients(problem, seeds, u)
    objective, _ = opt.make_objective(problem)
    args = opt.objective_args(problem, seeds)
    x64 = lambda a: jnp.asarray(a, jnp.float64)
    log_f = lambda z: jnp.log(objective(x64(lo) + z * x64(hi - lo), args))
    jac = np.asarray(jax.jacfwd(log_f)(x64(u)))  # (n, obj, n, var)
    want = np.einsum("nonv->nov", jac)
    np.testing.assert_allclose(got[:2], want[:2], rtol=2e-4)  # O(h²): 4e-5 here, 4e-7 at h/10
    np.testing.assert_allclose(got[2:], want[2:], rtol=3e-2)  # O(h): 1.9 % at f_ns = 1 Hz


def test_one_road_front_only_for_its_figure():
    # The paper's one-road front is drawn in Fig. 8 and used nowhere else: without figures (or
    # with other objectives, or one road) it is not optimized.
    from qcm_jax import scenario as sc_lib
    from qcm_jax.study import runs_one_road

    settings = sc_lib.defaults()
    settings["simulation"]["seeds"] = 8
    assert runs_one_road(settings, figures=True)
    assert not runs_one_road(settings, figures=False)
    settings["optimize"]["objectives"] = ["acc_rms", "travel_max"]
    assert not runs_one_road(settings, figures=True)
    settings["optimize"]["objectives"] = ["acc_rms", "fdyn_rms"]
    settings["simulation"]["seeds"] = 1
    assert not runs_one_road(settings, figures=True)
