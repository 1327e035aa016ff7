"""The example studies in scripts/ run: each at ``--quick`` sizes writes the files its docstring
promises, and they parse (CSV rows of the expected count, PNG images, JSON), with the numbers
each study is about where they can be checked without the study's own code (counts, seeds,
limits, the road file read back).

The scripts run in this process (``runpy`` with ``sys.argv`` set, as ``python scripts/X.py``
runs them), so they share the compiled programs; one of them also runs as its own process, to
show a script needs nothing from the test suite.
"""

from __future__ import annotations

import csv
import json
import math
import os
import runpy
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = ROOT / "scripts"
PNG = b"\x89PNG\r\n\x1a\n"

# What each script promises at --quick sizes: CSV files with their row counts, figures, JSON.
PROMISED = {
    "figs67_sweep.py": {"csv": {"sweep.csv": 12 * 3},
                        "png": ["fig6_acc_vs_fn.png", "fig7_fdyn_vs_fn.png"]},
    "monte_carlo_roads.py": {"csv": {"roads.csv": 256}, "png": ["histograms.png"]},
    "robust_three_objectives.py": {"csv": {"pareto.csv": None},
                                   "png": ["front.png", "designs.png"]},
    "measured_road.py": {"csv": {"road.csv": None, "results.csv": 2 * 2},
                         "png": ["road.png", "road_psd.png", "results.png"]},
    "gradient_tuning.py": {"csv": {"designs.csv": 2, "sensitivities.csv": 2 * 5},
                           "png": ["paths.png"]},
}


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _run_in_process(name: str, out: Path, monkeypatch, *extra: str) -> str:
    monkeypatch.setattr(sys, "argv", [str(SCRIPTS / name), "--quick", "--out", str(out),
                                      *extra])
    with pytest.raises(SystemExit) as exited:
        runpy.run_path(str(SCRIPTS / name), run_name="__main__")
    assert exited.value.code == 0


def _check_promised(name: str, out: Path) -> dict:
    promised = PROMISED[name]
    tables = {}
    for csv_name, n_rows in promised["csv"].items():
        rows = _rows(out / csv_name)
        assert rows, csv_name
        if n_rows is not None:
            assert len(rows) == n_rows, csv_name
        tables[csv_name] = rows
    for png in promised["png"]:
        data = (out / png).read_bytes()
        assert data.startswith(PNG) and len(data) > 20_000, png  # a drawn figure, not a stub
    summary = json.loads((out / "summary.json").read_text())
    assert summary["settings"]["quick"] is True
    return {"tables": tables, "summary": summary}


def test_every_script_is_tested_and_documented():
    names = sorted(p.name for p in SCRIPTS.glob("*.py"))
    assert names == sorted(PROMISED)
    for name in names:
        text = (SCRIPTS / name).read_text()
        doc = text.split('"""')[1]
        assert "--quick" in doc and "Writes into ``--out``" in doc, name
        for promised in [*PROMISED[name]["csv"], *PROMISED[name]["png"], "summary.json"]:
            assert f"``{promised}``" in doc, (name, promised)  # the docstring lists it
        assert "qcm_jax.cli" not in text and "subprocess" not in text, name  # the Python API


def test_figs67_sweep(tmp_path, monkeypatch, capsys):
    _run_in_process("figs67_sweep.py", tmp_path, monkeypatch)
    got = _check_promised("figs67_sweep.py", tmp_path)
    rows = got["tables"]["sweep.csv"]
    fn = sorted({float(r["f_ns"]) for r in rows})
    assert fn == pytest.approx(np.linspace(0.5, 6.0, 12).tolist())
    assert sorted({float(r["xi"]) for r in rows}) == [0.1, 0.3, 0.7]
    for r in rows:  # eq. 14 at the paper's 250 kg, over 4 roads, none failed
        assert float(r["k_s"]) == pytest.approx(250 * (2 * math.pi * float(r["f_ns"])) ** 2)
        assert r["seeds"] == "4" and r["n_failed"] == "0"
    # The summary's comfortable range is what the CSV's means say.
    for entry in got["summary"]["per_xi"]:
        ok = [float(r["f_ns"]) for r in rows if float(r["xi"]) == entry["xi"]
              and float(r["acc_rms_mean"]) <= 0.315]
        assert entry["comfortable_fn_hz"] == (pytest.approx([min(ok), max(ok)]) if ok else None)
    assert "Figs. 6-7 sweep: 144 simulations" in capsys.readouterr().out


def test_monte_carlo_roads(tmp_path, monkeypatch):
    _run_in_process("monte_carlo_roads.py", tmp_path, monkeypatch)
    got = _check_promised("monte_carlo_roads.py", tmp_path)
    rows = got["tables"]["roads.csv"]
    assert [int(r["seed"]) for r in rows] == list(range(256))
    acc = np.array([float(r["acc_rms"]) for r in rows])
    assert np.isfinite(acc).all() and len(set(acc.tolist())) > 200  # each road its own
    stats = got["summary"]["statistics"]["acc_rms"]
    assert stats["mean"] == pytest.approx(acc.mean(), rel=1e-9)
    assert stats["p95"] == pytest.approx(np.quantile(acc, 0.95), rel=1e-9)
    assert stats["fraction_above_limit"] == pytest.approx((acc > 0.315).mean())
    assert got["summary"]["statistics"]["fdyn_rms"]["limit"] == 625.0  # 25 % of 250 kg · 10


def test_robust_three_objectives(tmp_path, monkeypatch):
    _run_in_process("robust_three_objectives.py", tmp_path, monkeypatch)
    got = _check_promised("robust_three_objectives.py", tmp_path)
    rows = got["tables"]["pareto.csv"]
    f = np.array([[float(r[m]) for m in ("acc_rms", "fdyn_rms", "travel_max")] for r in rows])
    assert all(r["feasible"] == "1" for r in rows) and (f[:, 2] <= 0.02).all()
    # mutually non-dominated, by brute force
    le = (f[None, :, :] <= f[:, None, :]).all(-1)
    lt = (f[None, :, :] < f[:, None, :]).any(-1)
    assert not (le & lt).any()
    assert sum(r["knee"] == "1" for r in rows) == 1
    for r in rows:  # hardware inside the box; f_ns, ξ_s at the nominal 250 kg (eq. 14)
        k, b = float(r["k_s"]), float(r["b_s"])
        assert 5000 <= k <= 40000 and 200 <= b <= 5000
        assert float(r["xi"]) == pytest.approx(b / (2 * math.sqrt(250 * k)))
    s = got["summary"]
    assert [(c["sprung_mass"], c["speed"]) for c in s["knee_cases"]] == [(250, 20), (350, 20)]
    assert 0 < s["hypervolume"]["ratio"] <= 1.05


def test_measured_road(tmp_path, monkeypatch):
    _run_in_process("measured_road.py", tmp_path, monkeypatch)
    got = _check_promised("measured_road.py", tmp_path)
    road = np.genfromtxt(tmp_path / "road.csv", delimiter=",", names=True)
    assert road["x"][0] == 0.0 and road["h"][0] == 0.0 and (np.diff(road["x"]) > 0).all()
    steps = np.diff(road["x"])
    assert 0.03 <= steps.min() and steps.max() <= 0.07  # irregular stations ~5 cm apart
    assert road["x"][-1] == pytest.approx(60.0, abs=0.1)
    rows = got["tables"]["results.csv"]
    assert {(float(r["speed"]), float(r["f_ns"])) for r in rows} == {
        (v, f) for v in (10.0, 20.0) for f in (1.0, 2.0)}
    d, before = got["summary"]["descriptors"], got["summary"]["descriptors_before_defects"]
    assert d["iso_class"] in "ABCDEFGH"
    assert d["iri_m_per_km"] > before["iri_m_per_km"] > 0  # the hump and the pothole count
    # The user's own file: the same road given with --road reads to the same numbers.
    again = tmp_path / "again"
    _run_in_process("measured_road.py", again, monkeypatch, "--road", str(tmp_path / "road.csv"))
    assert not (again / "road.csv").exists()
    assert _rows(again / "results.csv") == rows


def test_a_script_runs_as_its_own_process(tmp_path):
    # As a program a script turns JAX's persistent compilation cache on, as the CLI does (its
    # programs land in $QCM_JAX_CACHE_DIR, here a folder of the test's own).
    cache = tmp_path / "xla"
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTEST")}
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    env["QCM_JAX_CACHE_DIR"] = str(cache)
    done = subprocess.run([sys.executable, str(SCRIPTS / "monte_carlo_roads.py"), "--quick",
                           "--roads", "16", "--out", str(tmp_path)], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "Monte Carlo: 16 roads" in done.stdout
    assert len(_rows(tmp_path / "roads.csv")) == 16
    assert any(cache.iterdir())


def test_the_package_leaves_the_scripts_out():
    # pyproject's discovery finds namespace packages (folders without __init__.py, as
    # scripts/ is): only its include keeps the examples out of the wheel.
    import tomllib

    from setuptools import find_namespace_packages

    find = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"][
        "packages"]["find"]
    assert "scripts" in find_namespace_packages(str(ROOT))  # what the include must drop
    found = find_namespace_packages(str(ROOT), include=find["include"])
    assert "qcm_jax" in found and all(p.split(".")[0] == "qcm_jax" for p in found)


def test_gradient_tuning(tmp_path, monkeypatch):
    _run_in_process("gradient_tuning.py", tmp_path, monkeypatch)
    got = _check_promised("gradient_tuning.py", tmp_path)
    designs = got["tables"]["designs.csv"]
    assert [float(d["sprung_mass"]) for d in designs] == [250.0, 350.0]
    import qcm_jax as q

    seeds = range(got["summary"]["settings"]["seeds"])
    for d in designs:
        m_s, f_ns, xi = float(d["sprung_mass"]), float(d["f_ns"]), float(d["xi"])
        assert 1.0 <= f_ns <= 4.0 and 0.1 <= xi <= 0.9
        assert float(d["fdyn_limit"]) == 0.25 * m_s * 10.0  # eq. 3
        # The tuned design, simulated again here: feasible, and no worse than the grid's best
        # feasible design (which was simulated with no derivative at all).
        sc = q.Scenario(vehicle=q.Vehicle(sprung_mass=m_s), road=q.RoadSpec(k=3.0, length=30.0),
                        speed=40.0)
        k_s, b_s = q.stiffness_damping(m_s, f_ns, xi)
        m = q.simulate(sc, [k_s], [b_s], seeds)
        assert float(m.acc_rms.mean()) == pytest.approx(float(d["acc_rms"]), rel=1e-6)
        assert float(m.fdyn_rms.mean()) <= float(d["fdyn_limit"])
        assert float(d["acc_rms"]) <= float(d["grid_acc_rms"]) * (1 + 1e-6)
        assert float(d["grid_fdyn_rms"]) <= float(d["fdyn_limit"])
        # d(RMS z̈_s)/d(m_s) with the hardware fixed, against central differences of ordinary
        # simulate calls (float32: a step of 2 kg keeps rounding well below the difference).
        row = next(r for r in got["tables"]["sensitivities.csv"]
                   if float(r["sprung_mass"]) == m_s and r["parameter"] == "sprung_mass")

        def acc(mass):
            s = sc._replace(vehicle=sc.vehicle._replace(sprung_mass=mass))
            return float(q.simulate(s, [k_s], [b_s], seeds).acc_rms.mean())

        fd = (acc(m_s + 2.0) - acc(m_s - 2.0)) / 4.0
        assert float(row["d_acc_rms"]) == pytest.approx(fd, rel=2e-2)
        # The road's K scales every height by 2^K: d ln(RMS)/dK = ln 2 exactly (linear model).
        k_row = next(r for r in got["tables"]["sensitivities.csv"]
                     if float(r["sprung_mass"]) == m_s and r["parameter"] == "road_k")
        for metric in ("acc_rms", "fdyn_rms"):
            assert float(k_row[f"elasticity_{metric}"]) == pytest.approx(math.log(2), rel=1e-4)
