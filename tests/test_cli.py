"""The command line: outputs, JSON shape, and the bad-input contract (exit 2, one line, no file).

Commands run in-process through ``qcm_jax.cli.main`` (fast); the installed console script's
own process is checked in tests/test_cli_bad_input.py and tests/test_cli_errors.py.
"""

import csv
import json

import numpy as np
import pytest

from qcm_jax.cli import main
from qcm_jax.road import RoadSpec, road_samples


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_simulate_json_has_documented_keys(capsys):
    code, out, err = run(capsys, "simulate", "--fn", "1", "1.2", "--xi", "0.2", "--seeds", "2",
                         "--json")
    assert code == 0, err
    doc = json.loads(out)
    assert len(doc["results"]) == 4
    keys = {"f_ns", "xi", "k_s", "b_s", "seed", "speed", "road_k", "acc_rms", "fdyn_rms",
            "travel_rms", "safety_margin", "comfort", "safe"}
    assert keys <= set(doc["results"][0])
    assert doc["meta"]["settings"]["simulation"]["seeds"] == 2
    r = doc["results"][0]
    assert r["safety_margin"] == pytest.approx(1 - r["fdyn_rms"] / 2500.0)
    assert {row["seed"] for row in doc["results"]} == {0, 1}


def test_simulate_out_writes_csv_and_meta(tmp_path, capsys):
    out = tmp_path / "run"
    code, _, err = run(capsys, "simulate", "--fn", "1:2:3", "--xi", "0.2", "--out", str(out))
    assert code == 0, err
    rows = list(csv.DictReader(open(out / "results.csv")))
    assert [float(r["f_ns"]) for r in rows] == [1.0, 1.5, 2.0]
    meta = json.load(open(out / "meta.json"))
    import jax

    assert meta["versions"]["jax"] == jax.__version__
    # A rerun into the same non-empty folder is refused without --force ...
    code, _, err = run(capsys, "simulate", "--out", str(out))
    assert code == 2 and "--force" in err
    # ... and allowed with it.
    assert run(capsys, "simulate", "--out", str(out), "--force")[0] == 0


def test_a_long_table_says_where_its_other_rows_are(tmp_path, capsys):
    # 41 rows: the terminal shows 40, then says where the rest is.
    argv = ["simulate", "--fn", "1:2:41", "--xi", "0.2"]
    code, out, err = run(capsys, *argv)
    assert code == 0, err
    last = out.rstrip().splitlines()[-1]
    assert last == "... 1 more row (write them all with --out DIR or --json)"
    code, out, err = run(capsys, *argv, "--out", str(tmp_path / "run"))
    assert code == 0, err
    csv_path = tmp_path / "run" / "results.csv"
    assert out.rstrip().splitlines()[-1] == f"... 1 more row (all in {csv_path})"
    assert len(list(csv.DictReader(open(tmp_path / "run" / "results.csv")))) == 41


def test_road_csv_is_the_road_simulate_drives(tmp_path, capsys):
    path = tmp_path / "road.csv"
    code, _, err = run(capsys, "road", "--seed", "7", "--speed", "20", "--out", str(path))
    assert code == 0, err
    data = np.genfromtxt(path, delimiter=",", names=True)
    h = np.asarray(road_samples(RoadSpec(), [7], 20.0, 1e-3))[0]
    np.testing.assert_allclose(data["h"], h, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(data["x"], np.arange(h.size) * 1e-3 * 20.0)
    assert data.dtype.names == ("x", "h")  # what --road-file reads back


def test_road_plot_and_psd(tmp_path, capsys):
    fig, psd = tmp_path / "roads.png", tmp_path / "psd.png"
    code, _, err = run(capsys, "road", "--road-k", "2", "3", "4", "5", "--plot", str(fig),
                       "--psd", str(psd))
    assert code == 0, err
    assert fig.stat().st_size > 10_000 and psd.stat().st_size > 10_000


def test_response_and_wheel_load_draw_their_figures(tmp_path, capsys):
    response, wheel = tmp_path / "response.png", tmp_path / "wheel.png"
    code, _, err = run(capsys, "response", "--fn", "1", "1.5", "--xi", "0.3", "--comfort",
                       "weighted", "--plot", str(response))
    assert code == 0, err
    # One design on PAPER's road in float64: test_simulate's trajectories (one compile).
    code, _, err = run(capsys, "wheel-load", "--fn", "1.0", "--xi", "0.12", "--x64", "--plot",
                       str(wheel))
    assert code == 0, err
    assert response.stat().st_size > 10_000 and wheel.stat().st_size > 10_000


def test_config_show_round_trips(tmp_path, capsys):
    code, out, _ = run(capsys, "config", "--show", "--speed", "40", "--road-k", "3")
    assert code == 0
    path = tmp_path / "s.toml"
    path.write_text(out)
    code, out2, _ = run(capsys, "config", "--config", str(path))
    assert code == 0 and "speed = 40.0" in out2 and "k = 3.0" in out2


def test_config_file_is_used_and_flags_override(tmp_path, capsys):
    path = tmp_path / "s.toml"
    path.write_text("[simulation]\nspeed = 40.0\nseeds = 2\n")
    code, out, _ = run(capsys, "simulate", "--config", str(path), "--seeds", "1", "--json")
    doc = json.loads(out)
    assert code == 0 and len(doc["results"]) == 1 and doc["results"][0]["speed"] == 40.0


BAD = [
    ["simulate", "--speed", "-3"],
    ["simulate", "--speed"],
    ["simulate", "--speed", "fast"],
    ["simulate", "--speed", "nan"],
    ["simulate", "--length", "0"],
    ["simulate", "--dt", "0"],
    ["simulate", "--dt", "0.01"],
    ["simulate", "--fn", "1,a"],
    ["simulate", "--fn", "3:1:4"],
    ["simulate", "--fn", "1:3:0"],
    ["simulate", "--xi", "0"],
    ["simulate", "--xi", "-0.1"],
    ["simulate", "--ks", "1000"],
    ["simulate", "--seeds", "0"],
    ["simulate", "--seeds", "1.5"],
    ["simulate", "--seed", "-1"],
    ["simulate", "--sprung-mass", "0"],
    ["simulate", "--tyre-stiffness", "-1"],
    ["simulate", "--iso-class", "Q"],
    ["simulate", "--method", "fourier"],
    ["simulate", "--transient", "skip"],
    ["simulate", "--bogus"],
    ["simulate", "--config", "/no/such/file.toml"],
    ["road", "--speed", "0"],
    ["road", "--iso-class", "Z"],
    ["road", "--road-k", "x"],
    ["config", "--dt", "-1"],
    ["nonsense"],
]  # a bare `qcm-jax` prints the usage with every command: tests/test_cli_errors.py


@pytest.mark.parametrize("argv", BAD, ids=lambda a: " ".join(a) or "empty")
def test_bad_input_exit_2_one_line_no_file(argv, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out_dir = tmp_path / "out"
    extra = ["--out", str(out_dir)] if argv and argv[0] in ("simulate",) else []
    code, out, err = run(capsys, *argv, *extra)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("qcm-jax: error:")
    assert "Traceback" not in err
    assert not out_dir.exists()
    assert list(tmp_path.iterdir()) == []


def test_bad_config_key_names_file_line_and_suggestion(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text("[simulation]\nsped = 40.0\n")
    code, _, err = run(capsys, "simulate", "--config", str(path))
    assert code == 2
    assert "bad.toml:2" in err and "did you mean 'speed'" in err


def test_unwritable_out_is_refused_before_computing(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    code, _, err = run(capsys, "simulate", "--out", str(blocker / "sub"))
    assert code == 2 and len(err.strip().splitlines()) == 1


def test_every_setting_of_the_schema_is_a_flag_of_some_command():
    # The flags are derived from the schema: a new setting (as tyre_damping was) cannot be
    # forgotten on the command line. Booleans have flags of their own (--x64, --constrained,
    # --no-polish), spelled by hand.
    from qcm_jax.cli import _args
    from qcm_jax.scenario import SCHEMA

    tables = (_args._SCENARIO_FLAGS + _args._SINGLE_ROAD + _args._DESIGN + _args._SWEEP_AXES
              + _args._OPTIMIZE)
    covered = {(section, key) for _, section, key, _, _ in tables}
    missing = [(s, k) for s, fields in SCHEMA.items() for k, f in fields.items()
               if f.kind != "bool" and (s, k) not in covered]
    assert not missing
    from qcm_jax.cli import build_parser

    parser = build_parser()
    text = " ".join(action.help or "" for sub in parser._subparsers._group_actions
                    for p in sub.choices.values() for action in p._actions)
    assert "tyre damping c_p" in text
