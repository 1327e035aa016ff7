"""Smoke tests of the benchmark scripts: each ``main()`` runs at ``--quick`` sizes and writes JSON
with the expected structure, and the helpers they rely on are right.

The scripts live outside the package (benchmarks/ is not importable), so they are loaded from
their files. The numbers themselves are not checked (they depend on the machine); the baselines'
agreement with qcm_jax is, since a benchmark of the wrong workload is worthless.
"""

import importlib.util
import json
import math
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


def _load(name):
    spec = importlib.util.spec_from_file_location(f"bench_{name}", BENCH / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def common():
    return _load("_common")


def test_loglog_slope_recovers_power_laws(common):
    x = np.array([1e3, 1e4, 1e5, 1e6])
    assert common.loglog_slope(x, 3e-7 * x) == pytest.approx(1.0)
    assert common.loglog_slope(x, 2.0 * x**0.5) == pytest.approx(0.5)
    assert math.isnan(common.loglog_slope([1.0], [1.0]))


def test_design_split_covers_the_batch_exactly(common):
    for n in (1, 10, 100, 1000, 10_000, 100_000):
        seeds, designs = common.design_split(n)
        assert seeds * designs == n and seeds == min(n, 10)
    with pytest.raises(ValueError, match="n_simulations"):
        common.design_split(0)


def test_peak_is_the_product_of_its_factors(common):
    info = {"cores": 2, "cpu_mhz": 2500.0, "cpu_max_mhz": None, "simd": "avx512f",
            "fp32_lanes": 16}
    peak = common.cpu_peak(info)
    assert peak["peak_gflops_1_fma_unit"] == pytest.approx(2 * 2.5 * 16 * 2)
    assert peak["peak_gflops"] == pytest.approx(2 * 2.5 * 16 * 2 * 2)  # 2 units for AVX-512
    info.update(simd="avx2", fp32_lanes=8, cpu_max_mhz=3000.0)
    assert common.cpu_peak(info)["peak_gflops"] == pytest.approx(2 * 3.0 * 8 * 2)


def test_a_measured_peak_is_the_basis_when_given(common):
    info = {"cores": 2, "cpu_mhz": 2600.0, "cpu_max_mhz": None, "simd": "avx512f",
            "fp32_lanes": 16, "cpu_model": "test CPU"}
    measured = {"gflops_all_cores": 400.0, "gflops_per_core": [200.0, 200.0],
                "vector_fmas_per_nominal_cycle_per_core": 2.4, "probe": "p"}
    peak = common.cpu_peak(info, measured)
    assert peak["basis"] == "measured" and peak["peak_gflops"] == 400.0
    assert peak["peak_gflops_formula"] == pytest.approx(332.8)
    assert "Measured" in common.describe_peak(info, peak)
    assert common.cpu_peak(info, None)["basis"] == "formula"
    assert common.measure_fma_peak(dict(info, simd="sse")) is None  # no probe for that ISA


@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")
def test_the_fma_probe_measures_something_plausible(common):
    info = dict(common.machine_info(), cores=1)
    measured = common.measure_fma_peak(info, iterations=2_000_000)
    if info["simd"] not in ("avx512f", "avx2"):
        assert measured is None  # no probe for this instruction set
    else:
        assert measured is not None and 1.0 < measured["gflops_all_cores"] < 2000.0


def test_flop_count_follows_from_the_model(common):
    """The documented count, recounted from the state-space model itself (FMA = 2 flops):
    advance = n muls + n² FMAs, outputs = one multiply per nonzero of C and one per output's
    input term (C B_1 + D, the first of each row a mul), sums = m FMAs, then max |F_dyn|, the
    lift-off compare and count."""
    from qcm_jax.vehicle import PAPER_VEHICLE, state_space

    A, B, C, D = state_space(PAPER_VEHICLE, np.array([2.5e4]), np.array([1.5e3]), xp=np)
    n, m = A.shape[-1], C.shape[-2]
    nonzeros = int(np.count_nonzero(C[0])) + m
    expected = {"advance": n + 2 * n * n, "outputs": 2 * nonzeros - m, "sums": 2 * m,
                "max_abs_compare_count": 5}
    assert common.FLOP_BREAKDOWN == expected
    assert common.FLOPS_PER_SIM_STEP == sum(expected.values())


def test_foh_matrices_match_scipy_cont2discrete():
    """The numpy baseline's discretization against scipy's own FOH (an independent code)."""
    from scipy.signal import cont2discrete

    from qcm_jax.vehicle import PAPER_VEHICLE, state_space

    bench = _load("bench_simulate")
    A, B, Cm, D = state_space(PAPER_VEHICLE, np.array([2.5e4]), np.array([1.5e3]), xp=np)
    ad, b0, b1 = bench.foh_matrices(A, B, 1e-3)
    # cont2discrete's FOH form: x' = Ad x + Bd u_k with state shift; its Ad is the same e^{A dt}
    ad_ref, bd_ref, *_ = cont2discrete((A[0], B[0], Cm[0], D[0]), 1e-3, method="foh")
    np.testing.assert_allclose(ad[0], ad_ref, rtol=1e-12, atol=1e-14)
    # and the shifted input matrix is A_d B_1 + B_0 (see qcm_jax.simulate's docstring)
    np.testing.assert_allclose((ad[0] @ b1[0] + b0[0])[:, None], bd_ref, rtol=1e-9, atol=1e-14)


def test_bench_simulate_overhead_quick(tmp_path):
    # simulate against the kernel alone, this tree beside a baseline (here the same tree)
    bench = _load("bench_simulate")
    out = tmp_path / "overhead.json"
    bench.main(["--overhead", "--quick", "--rounds", "1", "--baseline",
                str(Path(bench.__file__).resolve().parents[1]), "--out", str(out)])
    data = json.loads(out.read_text())
    assert set(data["summary"]) == {"this", "baseline"}
    for row in data["summary"].values():
        assert row["simulate_best_s"] > 0 and row["kernel_best_s"] > 0
        assert row["simulate_over_kernel"] == row["simulate_best_s"] / row["kernel_best_s"]
        assert len(row["rounds"]) == 1


@pytest.mark.slow  # > 15 s; covered in CI by the cheaper tests beside it
def test_bench_simulate_quick(tmp_path):
    bench = _load("bench_simulate")
    out = tmp_path / "simulate.json"
    res = bench.main(["--quick", "--out", str(out)])
    data = json.loads(out.read_text())
    for key in ("machine", "peak", "flops_per_sim_step", "scenario", "time_domain", "spectral",
                "memory", "lsim", "numpy", "cli", "figs67", "ratios", "tyre_damper"):
        assert key in data, key
    for key in ("cpu_model", "cores", "jax", "jaxlib", "date"):
        assert key in data["machine"]
    assert [r["n_simulations"] for r in data["time_domain"]] == list(bench.QUICK_BATCHES)
    for row in data["time_domain"]:
        for key in ("best_s", "compile_s", "simulations_per_s", "steps_per_s", "gflops",
                    "percent_of_peak"):
            assert row[key] >= 0, key
    assert data["memory"][0]["peak_rss_mib"] > 0
    assert set(data["numpy"]) == {"float32", "float64"}
    # The baselines simulate the same thing as qcm_jax (float32 rounding only).
    assert data["lsim"]["max_rel_diff_rms_vs_qcm_jax"] < 1e-3
    assert data["numpy"]["float64"]["max_rel_diff_rms_vs_qcm_jax"] < 1e-3
    for key in ("no_cache_s", "cache_fill_s", "cached_s"):
        assert data["cli"][key] > 0
    assert data["figs67"]["n_simulations"] == 5 * 2 * 2
    assert set(data["ratios"]["vs_lsim"]) == {"1", "10"}
    assert res["scenario"]["steps"] == 834


@pytest.mark.slow  # > 15 s; covered in CI by the cheaper tests beside it
def test_bench_scaling_quick(tmp_path):
    bench = _load("bench_scaling")
    res = bench.main(["--quick", "--out-dir", str(tmp_path)])
    data = json.loads((tmp_path / "scaling.json").read_text())
    for key in ("machine", "peak", "steps", "batch", "devices", "slopes", "figures"):
        assert key in data, key
    assert [r["steps"] for r in data["steps"]] == list(bench.QUICK_STEPS)
    assert [r["n_simulations"] for r in data["batch"]] == list(bench.QUICK_BATCHES)
    assert {r["devices"] for r in data["devices"]} == {1, 2}
    assert all("error" not in r for r in data["devices"]), data["devices"]
    assert set(data["slopes"]) == {"steps", "steps_ge_10k", "batch_ge_1k", "batch_all"}
    assert (tmp_path / "scaling.png").stat().st_size > 0
    assert (tmp_path / "scaling_steps.png").stat().st_size > 0
    assert res["slopes"]["steps"] == data["slopes"]["steps"]


@pytest.mark.slow
def test_bench_distributed_quick(tmp_path):
    result = _load("bench_distributed").main(["--quick", "--out", str(tmp_path / "d.json")])
    assert result


@pytest.mark.slow
def test_bench_reproduce_quick(tmp_path):
    result = _load("bench_reproduce").main(["--quick", "--no-stages", "--out",
                                            str(tmp_path / "r.json")])
    assert result


def test_bench_figures_replays_a_capture(tmp_path, capsys):
    # A capture holds each figure call's arguments; replaying draws and saves the figures
    # (sweep_figures' generator one figure at a time) and --compare finds them identical.
    import pickle
    from types import SimpleNamespace

    from qcm_jax.plots import sweep_figures

    bench = _load("bench_figures")
    coords = {"speed": np.array([20.0]), "road_k": np.array([2.0]), "seed": np.arange(2),
              "f_ns": np.linspace(0.5, 3.0, 5), "xi": np.linspace(0.1, 0.9, 5)}
    values = {m: np.random.default_rng(0).uniform(0.2, 1.0, (1, 1, 2, 5, 5))
              for m in ("acc_rms", "fdyn_rms")}
    result = SimpleNamespace(coords=coords, values=values)  # what sweep_figures reads
    calls = [{"command": "c", "function": "plot_history", "kwargs": {},
              "args": (np.arange(4), np.arange(4.0))},
             {"command": "s", "function": "sweep_figures", "args": (result,),
              "kwargs": {"road_length": 20.0, "fdyn_limit": 625.0, "maps": False}}]
    capture = tmp_path / "cap.pkl"
    capture.write_bytes(pickle.dumps(calls))
    bench.main(["--replay", str(capture), "--png", str(tmp_path / "a"), "--repeat", "1",
                "--json", str(tmp_path / "t.json")])
    rows = json.loads((tmp_path / "t.json").read_text())["figures"]
    names = [name for name, _ in sweep_figures(result, road_length=20.0, fdyn_limit=625.0,
                                               maps=False)]
    assert [r["figure"] for r in rows] == ["c_history.png"] + [f"s_{n}" for n in names]
    assert all(r["min_s"] > 0 and r["bytes"] > 10_000 for r in rows)
    shutil.copytree(tmp_path / "a", tmp_path / "b")
    capsys.readouterr()
    bench.main(["--compare", str(tmp_path / "a"), str(tmp_path / "b")])
    assert capsys.readouterr().out.count("pixels differing  0.000%") == len(rows)
