"""Measured roads: reading CSV and OpenCRG files, their one-line refusals, resampling to the
time grid, the round trip through ``qcm-jax road --out``, and simulations over them against
scipy's lsim."""

import json
import sys

import numpy as np
import pytest

from qcm_jax import profiles, road
from qcm_jax.cli import main
from qcm_jax.errors import InputError
from qcm_jax.road import RoadSpec
from qcm_jax.simulate import Scenario, simulate
from qcm_jax.vehicle import state_space, stiffness_damping

from _one_line import assert_refused


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def write(tmp_path, text, name="road.csv"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_csv_any_spacing_any_column_order_comments(tmp_path):
    path = write(tmp_path, "# measured 2026\nh,x\n0.0,10\n\n0.01,10.5\n-0.02,12.25\n0,20\n")
    p = profiles.read_profile(path)
    np.testing.assert_array_equal(p.x, [10, 10.5, 12.25, 20])
    np.testing.assert_array_equal(p.h, [0, 0.01, -0.02, 0])
    assert p.length == 10.0 and str(path) in repr(p)


def test_resampled_linearly_on_the_time_grid():
    # A piecewise-linear road: between its points the samples are on the straight lines.
    p = profiles.RoadProfile([5.0, 6.0, 8.0, 9.5], [0.0, 0.02, -0.02, 0.01])
    v, dt = 10.0, 1e-3  # 1 cm per step, from x = 5 m
    h = profiles.profile_samples(p, v, dt)
    assert h.shape == (451,)  # 4.5 m / 1 cm + 1
    x = 5.0 + np.arange(451) * 0.01
    expected = np.piecewise(x, [x < 6, (x >= 6) & (x < 8), x >= 8],
                            [lambda x: 0.02 * (x - 5), lambda x: 0.02 - 0.02 * (x - 6),
                             lambda x: -0.02 + 0.02 * (x - 8)])
    np.testing.assert_allclose(h, expected, atol=1e-15)
    # road_samples gives the same row for every seed: the seeds mean nothing on it.
    spec = profiles.with_profile(RoadSpec(), p)
    rows = np.asarray(road.road_samples(spec, [0, 5], v, dt, dtype=np.float64))
    np.testing.assert_array_equal(rows, np.stack([h, h]))
    assert road.road_grid(spec, v, dt) == (450, pytest.approx(4.5))


def test_profile_is_hashed_by_its_numbers_and_static_under_jit():
    import jax

    a = profiles.RoadProfile([0, 1, 2], [0, 1e-3, 0], source="a.csv")
    b = profiles.RoadProfile([0, 1, 2], [0, 1e-3, 0], source="b.csv")
    c = profiles.RoadProfile([0, 1, 2], [0, 2e-3, 0])
    assert a == b and hash(a) == hash(b) and a != c
    assert jax.tree_util.tree_leaves(RoadSpec(profile=a)) == jax.tree_util.tree_leaves(
        RoadSpec())
    with pytest.raises(AttributeError):
        a.x = None
    with pytest.raises(ValueError):
        a.x[0] = 1.0


@pytest.mark.parametrize("text, words", [
    ("", ["empty"]),
    ("0,0\n1,0\n", ["road.csv:1", "no header"]),
    ("x,h,z\n0,0,0\n1,0,0\n", ["road.csv:1", "column 3", "'z'", "unknown"]),
    ("x,height\n0,0\n", ["road.csv:1", "'height'", "unknown"]),
    ("x\n0\n1\n", ["road.csv:1", "'h'", "missing"]),
    ("x,h\n0,0\n1,nan\n2,0\n", ["road.csv", "line 3", "h = nan", "finite"]),
    ("x,h\n0,0\ninf,0\n", ["line 3", "x = inf"]),
    ("x,h\n0,0\n1,0\n1,0.1\n", ["line 4", "x = 1 m", "increase strictly"]),
    ("x,h\n0,0\n2,0\n1,0.1\n", ["line 4", "not above"]),
    ("x,h\n0,0\n", ["1 point", "at least 2"]),
    ("x,h\n0,0\n1,abc\n", ["road.csv:3", "column 2 (h)", "'abc'", "not a number"]),
    ("x,h\n0,0\n1,0,5\n", ["road.csv:3", "3 values"]),
])
def test_bad_csv_one_line_naming_file_line_column(tmp_path, text, words):
    path = write(tmp_path, text)
    with pytest.raises(InputError) as err:
        profiles.read_csv_profile(path, name="road.csv")
    message = str(err.value)
    assert "\n" not in message
    for word in words:
        assert word in message, message


def test_cli_refusals(tmp_path, capsys):
    good = write(tmp_path, "x,h\n" + "".join(f"{0.1 * i:.1f},0\n" for i in range(3000)))
    bad = write(tmp_path, "x,h\n0,0\n1,nan\n", "bad.csv")
    short = write(tmp_path, "x,h\n0,0\n1.5,0.01\n", "short.csv")  # 1.5 m: 0.05 s at 30 m/s
    assert_refused(["simulate", "--road-file", str(bad)], capsys, "bad.csv", "line 3", "nan")
    assert_refused(["simulate", "--road-file", str(tmp_path / "none.csv")], capsys, "none.csv",
                   "no such")
    assert_refused(["sweep", "--road-file", str(short), "--fn", "1", "--xi", "0.3"], capsys,
                   "short.csv", "wheel-hop period")
    assert_refused(["simulate", "--road-file", str(good), "--seeds", "3"], capsys, "--seeds",
                   "one measured road")
    assert_refused(["simulate", "--road-file", str(good), "--method", "spectral"], capsys,
                   "spectral")
    assert_refused(["road", "--road-file", str(good), "--road-k", "2", "3"], capsys,
                   "--road-k")
    assert_refused(["sweep", "--road-file", str(good), "--iso-class", "C", "--fn", "1"], capsys,
                   "--iso-class", "eq. 15")
    assert_refused(["response", "--road-file", str(good), "--plot", str(tmp_path / "H.png")],
                   capsys, "--road-file", "|H(f)|")
    assert not (tmp_path / "H.png").exists()
    assert_refused(["simulate", "--road-file", str(good), "--crg-v", "0.5"], capsys,
                   "crg_v", ".crg")
    assert_refused(["reproduce", "--road-file", str(good), "--out", str(tmp_path / "r")],
                   capsys, "reproduce")
    assert not (tmp_path / "r").exists()


def test_round_trip_through_road_out_and_simulate(tmp_path, capsys):
    # The exported road reads back to the same numbers, and simulating it is simulating the
    # synthetic seed (float32: the numbers the CLI drives by default).
    path = tmp_path / "road.csv"
    code, _, err = run(capsys, "road", "--seed", "3", "--speed", "25", "--out", str(path))
    assert code == 0, err
    with open(path) as f:
        assert f.readline().strip() == "x,h"
    data = np.genfromtxt(path, delimiter=",", names=True)
    h32 = np.asarray(road.road_samples(RoadSpec(), [3], 25.0, 1e-3))[0]
    np.testing.assert_array_equal(data["h"].astype(np.float32), h32)
    back = profiles.profile_samples(profiles.read_profile(path), 25.0, 1e-3)
    np.testing.assert_allclose(back, h32, rtol=1e-12, atol=0)
    args = ["--speed", "25", "--fn", "1.2", "3", "--xi", "0.25", "--json"]
    code, out_file, err = run(capsys, "simulate", "--road-file", str(path), *args)
    assert code == 0, err
    code, out_seed, err = run(capsys, "simulate", "--seed", "3", *args)
    assert code == 0, err
    rows_file, rows_seed = (json.loads(o)["results"] for o in (out_file, out_seed))
    for a, b in zip(rows_file, rows_seed):
        for key in ("acc_rms", "fdyn_rms", "travel_rms"):
            assert a[key] == pytest.approx(b[key], rel=1e-6), key


def _lsim_rms(profile, speed, dt, k_s, b_s, n_settle):
    """Independent reference: scipy's lsim of the quarter car over the interpolated road."""
    from scipy import signal

    t = np.arange(0.0, profile.length / speed + 1e-12, dt)
    x = profile.x[0] + t * speed
    u = np.interp(x, profile.x, profile.h)
    a, b, c, d = (np.asarray(m, np.float64)[0] for m in state_space(
        Scenario().vehicle, np.array([k_s]), np.array([b_s]), xp=np))
    _, y, _ = signal.lsim((a, b, c, d), u, t, interp=True)
    return np.sqrt(np.mean(y[n_settle:] ** 2, axis=0))


@pytest.mark.parametrize("transient", ["include", "discard"])
def test_simulation_over_a_measured_road_matches_lsim(transient):
    rng = np.random.default_rng(1)
    x = np.sort(rng.uniform(0, 120, 400))  # irregular stations
    x[0] = 0.0
    h = np.cumsum(rng.normal(0, 2e-3, x.size))
    p = profiles.RoadProfile(x, h, source="irregular")
    spec = profiles.with_profile(RoadSpec(), p)
    sc = Scenario(road=spec, speed=20.0, dt=1e-3, transient=transient, settle_time=1.5)
    k_s, b_s = stiffness_damping(250.0, np.array([1.3]), np.array([0.3]))
    m = simulate(sc, k_s, b_s, [0], dtype=np.float64)
    n_settle = 1500 if transient == "discard" else 0
    ref = _lsim_rms(p, 20.0, 1e-3, k_s[0], b_s[0], n_settle)
    got = np.array([m.acc_rms[0, 0], m.fdyn_rms[0, 0], m.travel_rms[0, 0]])
    np.testing.assert_allclose(got, ref, rtol=1e-6)


def test_crg_without_pyopencrg_says_how_to_install(tmp_path, monkeypatch):
    path = write(tmp_path, "not really a crg", "road.crg")
    monkeypatch.setitem(sys.modules, "pyopencrg", None)  # import fails as if not installed
    with pytest.raises(InputError, match=r"road\.crg.*pip install 'qcm-jax\[crg\]'"):
        profiles.read_crg_profile(path)


def test_crg_long_section_centre_and_offset(tmp_path, capsys):
    crg = pytest.importorskip("pyopencrg")
    from pyopencrg import generate

    def surface(u, v):
        return 0.01 * np.sin(2 * np.pi * u / 7.0) + 0.004 * v

    path = tmp_path / "sine.crg"
    generate.from_function(surface, 60.0, 3.0, 0.05, 0.25).save(str(path))
    for v in (0.0, 0.75):
        p = profiles.read_profile(path, crg_v=v)
        np.testing.assert_allclose(p.h - p.h[0], surface(p.x, v) - surface(p.x[0], v),
                                   atol=1e-6)
        assert p.length == pytest.approx(60.0)
    assert_refused(["simulate", "--road-file", str(path), "--crg-v", "9"], capsys, "crg_v",
                   "outside")
    bad = write(tmp_path, "garbage\n", "bad.crg")
    assert_refused(["simulate", "--road-file", str(bad)], capsys, "bad.crg", "OpenCRG")
    del crg
