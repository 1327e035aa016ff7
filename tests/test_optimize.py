"""The design problem: gradients, the NSGA-II front against a dense grid, the polish, Table 5."""

import json

import jax.numpy as jnp
import numpy as np
import pytest

from qcm_jax.cli import main
from qcm_jax.optimize import DesignProblem, make_objective, nondominated, objective_args
from qcm_jax.road import RoadSpec
from qcm_jax.selection import evaluate_conditions, paper_comparison_columns, paper_table5, recommend
from qcm_jax.simulate import Scenario


@pytest.mark.slow  # > 15 s; covered in CI by the cheaper tests beside it
def test_gradient_matches_finite_differences():
    short = Scenario(road=RoadSpec(length=60.0))
    problem = DesignProblem(scenario=short, dtype="float64", n_seeds=2)
    objective, _ = make_objective(problem)
    args = objective_args(problem, [0, 1])
    x = jnp.array([[1.3, 0.25], [2.2, 0.6]], jnp.float64)
    import jax

    jac = jax.jacfwd(lambda z: objective(z, args))(x)  # (2, 2 obj, 2, 2 var)
    h = 1e-6
    for i in range(2):
        for j in range(2):
            dx = jnp.zeros_like(x).at[i, j].set(h)
            fd = (objective(x + dx, args) - objective(x - dx, args))[i] / (2 * h)
            np.testing.assert_allclose(jac[i, :, i, j], fd, rtol=1e-5)


def test_nondominated_against_brute_force():
    rng = np.random.default_rng(3)
    f = np.round(rng.random((200, 2)), 2)
    f[5] = f[9]  # a duplicate
    f[17] = np.nan
    mask = nondominated(f)
    for i in range(len(f)):
        if not np.isfinite(f[i]).all():
            assert not mask[i]
            continue
        others = np.delete(f, i, 0)
        others = others[np.isfinite(others).all(1)]
        dominated = ((others <= f[i]).all(1) & (others < f[i]).any(1)).any()
        assert mask[i] == (not dominated)


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    """``qcm-jax reproduce`` at the paper's settings but a smaller NSGA-II (pop 60, 60
    generations) and two roads (so the one-road front is run too): one run, its files and its
    summary, for the tests of the front's quality and of what reproduce writes."""
    out = tmp_path_factory.mktemp("paper") / "paper"
    assert main(["reproduce", "--out", str(out), "--pop", "60", "--generations", "60",
                 "--seeds", "2", "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    pareto = np.genfromtxt(out / "pareto.csv", delimiter=",", names=True)
    return {"out": out, "summary": summary, "pareto": pareto}


def test_front_quality_against_dense_grid(paper_run):
    p = paper_run["pareto"]
    x = np.stack([p["f_ns"], p["xi"]], -1)
    f = np.stack([p["acc_rms"], p["fdyn_rms"]], -1)
    assert ((x[:, 0] >= 1.0) & (x[:, 0] <= 4.0) & (x[:, 1] >= 0.1) & (x[:, 1] <= 0.9)).all()
    assert nondominated(f).all()
    assert len(np.unique(x, axis=0)) >= 20
    hv = paper_run["summary"]["hypervolume"]
    assert hv["grid_designs"] >= 300 * 160
    assert hv["hv_ratio_to_grid"] >= 0.99
    assert hv["hv_final"] >= hv["hv_nsga2"]  # the polish never loses hypervolume


def test_recommended_design_is_the_papers(paper_run):
    r = paper_run["summary"]["recommended"]
    assert abs(r["f_ns"] - 1.0) < 0.1
    assert 0.12 <= r["xi"] <= 0.3
    assert 9000 < r["k_s"] < 11000


def test_recommend_rule_is_sequential():
    acc = {"normal": np.array([0.2, 0.2, 0.4]), "k2_v40": np.array([0.3, 0.2, 0.2]),
           "k3_v40": np.array([0.5, 0.7, 0.1])}
    fdyn = {"normal": np.array([100.0] * 3), "k2_v40": np.array([100.0] * 3),
            "k3_v40": np.array([700.0, 600.0, 100.0])}
    best, rank, rule = recommend(acc, fdyn, 2500.0)
    assert best == 1  # design 2 is out (normal), design 0 unsafe at K = 3
    assert rank[1] == 0 and "K = 3" in rule


def test_paper_designs_within_20_percent():
    paper = paper_table5()
    evals = evaluate_conditions(Scenario(), paper["k_s"], paper["b_s"], np.arange(8))
    cols = paper_comparison_columns(evals)
    for cond in ("normal", "k2_v40", "k3_v40"):
        for q in ("acc", "fdyn"):
            rel = cols[f"{q}_{cond}"] / cols[f"paper_{q}_{cond}"] - 1
            assert np.abs(rel).max() < 0.20, (cond, q, rel)


def test_reproduce_writes_everything(paper_run):
    out = paper_run["out"]
    for name in ("fig5_roads.png", "fig6_acc_vs_fn.png", "fig7_fdyn_vs_fn.png",
                 "fig8_pareto.png", "table5.csv", "table5.md", "table5_paper.csv",
                 "table5_paper.md", "report.md", "pareto.csv", "history.csv", "run.json"):
        assert (out / name).stat().st_size > 0, name
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["recommended"]) == {"f_ns", "xi", "k_s", "b_s"}
    report = (out / "report.md").read_text()
    assert "ξ ≈ 0.2" in report and "one road or many" in report.lower()
    header = (out / "table5_paper.csv").read_text().splitlines()[0].split(",")
    for cond in ("normal", "k2_v40", "k3_v40"):
        for c in ("acc", "acc_sd", "fdyn", "fdyn_sd", "paper_acc", "paper_fdyn"):
            assert f"{c}_{cond}" in header


def test_nsga_objective_is_simulate_bit_for_bit():
    # NSGA-II's objective traces the simulator (each design × road one lane of the kernel):
    # the numbers of simulate itself, bit for bit, at the paper's population and roads (each
    # design's recurrence computed once for its 8 roads: computed per lane, inside the
    # objective's program, 13 of these 100 designs differed in the last bits).
    import jax

    from qcm_jax.simulate import simulate
    from qcm_jax.vehicle import stiffness_damping

    short = Scenario(road=RoadSpec(length=40.0))
    seeds = list(range(8))
    problem = DesignProblem(scenario=short, n_seeds=len(seeds))
    rng = np.random.default_rng(0)
    x = jnp.asarray(np.stack([rng.uniform(1, 4, 100), rng.uniform(0.1, 0.9, 100)], -1),
                    jnp.float32)
    args = objective_args(problem, seeds)
    traced, _ = make_objective(problem)
    b = np.asarray(jax.jit(traced)(x, args))
    k_s, b_s = stiffness_damping(250.0, np.asarray(x[:, 0]), np.asarray(x[:, 1]))  # float32
    m = simulate(short, k_s, b_s, seeds)
    np.testing.assert_array_equal(b[:, 0], np.asarray(jnp.mean(m.acc_rms, axis=0)))
    np.testing.assert_array_equal(b[:, 1], np.asarray(jnp.mean(m.fdyn_rms, axis=0)))