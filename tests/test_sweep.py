"""Sweeps: labelled results, Monte Carlo statistics, outputs, and the paper's reading of
Figs. 6–7 checked on real sweep outputs."""

import csv

import numpy as np
import pytest

from qcm_jax.cli import main
from qcm_jax.serialize import load_npz_safe
from qcm_jax.simulate import Scenario, simulate
from qcm_jax.sweep import from_npz_arrays, run_sweep, summarize, summary_columns
from qcm_jax.vehicle import stiffness_damping

PAPER_XI = np.array([0.1, 0.3, 0.5, 0.7, 0.9])


@pytest.fixture(scope="module")
def figs67():
    """The paper's Figs. 6–7 grid at 0.25 Hz resolution over 3 road seeds (time domain)."""
    fn = np.linspace(0.0, 10.0, 41)
    return run_sweep(Scenario(), fn, PAPER_XI, [0, 1, 2])


def test_values_are_the_simulations_they_name(figs67):
    r = figs67
    i_fn, i_xi, i_seed = 7, 3, 2
    k, b = stiffness_damping(250.0, r.coords["f_ns"][i_fn], r.coords["xi"][i_xi])
    one = simulate(Scenario(), [k], [b], [r.coords["seed"][i_seed]])
    assert r.values["acc_rms"][0, 0, i_seed, i_fn, i_xi] == float(one.acc_rms[0, 0])
    assert r.values["fdyn_rms"][0, 0, i_seed, i_fn, i_xi] == float(one.fdyn_rms[0, 0])


def test_statistics_equal_direct_computation(figs67):
    per_seed = figs67.values["fdyn_rms"][0, 0]  # (seed, fn, xi)
    stats = summarize(figs67.values["fdyn_rms"])
    np.testing.assert_allclose(stats["mean"][0, 0], per_seed.mean(0), rtol=1e-12)
    np.testing.assert_allclose(stats["std"][0, 0], per_seed.std(0), rtol=1e-12)
    for q, name in ((5, "p05"), (50, "p50"), (95, "p95")):
        np.testing.assert_allclose(stats[name][0, 0], np.percentile(per_seed, q, axis=0))


def test_failed_simulations_are_not_averaged():
    values = np.array([[1.0, 2.0], [np.nan, 4.0], [3.0, np.nan]])[None, None]  # seed axis 2
    stats = summarize(values)
    np.testing.assert_allclose(stats["mean"][0, 0], [2.0, 3.0])


def test_paper_reading_of_fig6(figs67):
    acc = summarize(figs67.values["acc_rms"])["mean"][0, 0]  # (fn, xi)
    fn = figs67.coords["f_ns"]
    # RMS acceleration grows with f_ns (above the trivial f_ns = 0, no suspension) — for
    # ξ ≥ 0.3 everywhere; ξ = 0.1 dips slightly between 7.5 and 8.25 Hz (our finding).
    assert (np.diff(acc[1:, 1:], axis=0) > 0).all()
    assert (np.diff(acc[1 : np.searchsorted(fn, 7.5) + 1, 0]) > 0).all()
    # A lower ξ gives a lower acceleration at low f_ns and the order is reversed at high f_ns.
    # The paper puts the switch at "practically 4 Hz"; in our runs the adjacent pairs cross
    # between about 1.5 Hz (0.1 vs 0.3) and 7.5 Hz (0.7 vs 0.9).
    low = (fn > 0.1) & (fn <= 1.25)
    high = fn >= 8.0
    assert (np.diff(acc[low], axis=1) > 0).all()
    assert (np.diff(acc[high], axis=1) < 0).all()


def test_paper_reading_of_fig7(figs67):
    fdyn = summarize(figs67.values["fdyn_rms"])["mean"][0, 0]
    fn = figs67.coords["f_ns"]
    at = {f: np.argmin(np.abs(fn - f)) for f in (0.25, 1.0, 3.0, 8.0)}
    # Very high below 1 Hz, nearly flat from 1 to 3 Hz, rising after (ξ ≥ 0.3; ξ = 0.1 is
    # higher everywhere and checked below).
    for j in range(1, 5):
        assert fdyn[at[0.25], j] > 1.3 * fdyn[at[1.0], j]
        flat = fdyn[at[1.0] : at[3.0] + 1, j]
        assert flat.max() / flat.min() < 1.5
        assert fdyn[at[8.0], j] > 1.3 * fdyn[at[3.0], j]
    # ξ = 0.1 gives the highest F_dyn of the five ratios above 1 Hz.
    above = fn >= 1.0
    assert (fdyn[above, 0] >= fdyn[above, 1:].max(axis=1)).all()


def test_summary_columns_layout(figs67):
    cols = summary_columns(figs67)
    n = 41 * 5
    for c in ("f_ns", "xi", "k_s", "b_s", "speed", "road_k", "seeds"):
        assert cols[c].shape == (n,)
    for m in ("acc_rms", "fdyn_rms", "travel_rms"):
        for s in ("mean", "std", "p05", "p50", "p95"):
            assert cols[f"{m}_{s}"].shape == (n,)
    assert (cols["seeds"] == 3).all()


def test_speed_and_k_axes():
    r = run_sweep(Scenario(), [1.0, 2.0], [0.2], [0, 1], speeds=[20.0, 40.0], road_ks=[2.0, 3.0])
    assert r.shape == (2, 2, 2, 2, 1)
    # K + 1 doubles every RMS of a linear system exactly (same phases, amplitude × 2).
    np.testing.assert_allclose(r.values["acc_rms"][:, 1], 2 * r.values["acc_rms"][:, 0],
                               rtol=1e-5)
    one = simulate(Scenario(speed=40.0), *stiffness_damping(250.0, np.array([2.0]), 0.2), [1])
    assert r.values["fdyn_rms"][1, 0, 1, 1, 0] == float(one.fdyn_rms[0, 0])


def test_cli_sweep_outputs_agree(tmp_path, capsys):
    out = tmp_path / "sw"
    code = main(["sweep", "--fn", "0.5:4:8", "--xi", "0.1:0.9:5", "--seeds", "3", "--out",
                 str(out), "--quiet"])
    assert code == 0, capsys.readouterr().err
    rows = list(csv.DictReader(open(out / "sweep.csv")))
    assert len(rows) == 40
    npz = from_npz_arrays(load_npz_safe(out / "sweep.npz"))
    assert npz.dims == ("speed", "road_k", "seed", "f_ns", "xi")
    per_seed = npz.values["acc_rms"][0, 0]  # (seed, fn, xi)
    means = np.array([float(r["acc_rms_mean"]) for r in rows]).reshape(8, 5)
    np.testing.assert_allclose(means, per_seed.mean(0), rtol=1e-9)
    for name in ("fig6_acc_vs_fn.png", "fig7_fdyn_vs_fn.png", "design_maps.png", "meta.json"):
        assert (out / name).stat().st_size > 0


@pytest.mark.parametrize("argv", [
    ["sweep", "--fn", "4:1:5"],
    ["sweep", "--fn", "1:4:0"],
    ["sweep", "--xi", "0.1,x"],
    ["sweep", "--speed", "0"],
    ["sweep", "--seeds", "-2"],
    ["sweep", "--fn", "0:10:100000", "--xi", "0.1:0.9:1000", "--seeds", "100"],
])
def test_cli_sweep_bad_input(argv, tmp_path, capsys):
    out = tmp_path / "o"
    assert main([*argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1
    assert not out.exists()
