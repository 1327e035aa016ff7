"""Wrong invocations of every ``qcm-jax`` command: exit 2, one error line, nothing written.

The README promises: "Wrong input gives one line on stderr and exit status 2, and nothing is
written." Each case below runs ``qcm_jax.cli.main`` in-process with the working directory set to
a scratch folder holding a few prepared files (a regular file, a non-empty folder, TOML files
with mistakes, folders that are not outputs), and checks the status, that stderr is exactly one
line starting with ``qcm-jax: error:``, that no traceback appears, that stdout is empty, and
that the folder is exactly as before (no file created, changed or removed). A few cases go
through the installed console script too.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from qcm_jax import cli, scenario

# Cheap valid settings for each command, so that a mistake the CLI misses fails fast instead of
# running the paper's full study; a case's tokens come after these and override them.
BASE = {
    "simulate": ["simulate", "--length", "30", "--quiet"],
    "road": ["road", "--length", "30", "--quiet"],
    "sweep": ["sweep", "--length", "30", "--fn", "1", "2", "--xi", "0.3", "--no-figures",
              "--quiet"],
    "wheel-load": ["wheel-load", "--plot", "w.png", "--length", "30", "--quiet"],
    "response": ["response", "--plot", "r.png", "--quiet"],
    "optimize": ["optimize", "--length", "30", "--pop", "8", "--generations", "1", "--no-grid",
                 "--no-figures", "--no-polish", "--quiet"],
    "reproduce": ["reproduce", "--length", "30", "--pop", "8", "--generations", "1",
                  "--seeds", "1", "--quiet"],
    "config": ["config"],
}

# Mistakes every command with scenario flags must reject.
SCALAR_CASES = {
    "missing-value": ["--speed"],
    "not-a-number": ["--speed", "fast"],
    "negative-speed": ["--speed", "-30"],
    "zero-speed": ["--speed", "0"],
    "nan-speed": ["--speed", "nan"],
    "inf-speed": ["--speed", "inf"],
    "zero-dt": ["--dt", "0"],
    "negative-dt": ["--dt", "-0.001"],
    "negative-length": ["--length", "-5"],
    "zero-length": ["--length", "0"],
    "nan-length": ["--length", "NaN"],
    "zero-seeds": ["--seeds", "0"],
    "fractional-seeds": ["--seeds", "1.5"],
    "negative-seed": ["--seed", "-1"],
    "bad-choice": ["--method", "magic"],
    "unknown-flag": ["--no-such-flag"],
    "unknown-flag-value": ["--speeed", "30"],
    "config-missing": ["--config", "missing.toml"],
    "config-unknown-key": ["--config", "unknown_key.toml"],
    "config-unknown-section": ["--config", "unknown_section.toml"],
    "config-wrong-type-str": ["--config", "wrong_type.toml"],
    "config-wrong-type-int": ["--config", "wrong_int.toml"],
    "config-wrong-type-list": ["--config", "wrong_list.toml"],
    "config-negative": ["--config", "negative.toml"],
    "config-syntax": ["--config", "bad_syntax.toml"],
    "config-is-folder": ["--config", "full"],
}
VEHICLE_CASES = {
    "zero-mass": ["--sprung-mass", "0"],
    "negative-mass": ["--unsprung-mass", "-40"],
    "nan-mass": ["--sprung-mass", "nan"],
    "inf-stiffness": ["--tyre-stiffness", "inf"],
}
RUNTIME_CASES = {
    "devices-0": ["--devices", "0"],
    "devices-not-a-number": ["--devices", "two"],
    "process-id-out-of-range": ["--process-id", "5", "--num-processes", "2"],
    "num-processes-0": ["--num-processes", "0", "--process-id", "0"],
    "coordinator-alone": ["--coordinator", "localhost:1"],
    "kernel-unknown": ["--kernel", "turbo"],
}
DESIGN_CASES = {  # commands with --fn/--xi lists
    "fn-reversed-range": ["--fn", "4:1:5"],
    "fn-zero-count": ["--fn", "1:3:0"],
    "fn-fractional-count": ["--fn", "1:3:2.5"],
    "fn-two-part-range": ["--fn", "1:3"],
    "fn-no-values": ["--fn"],
    "fn-empty-item": ["--fn", "1,,2"],
    "fn-negative": ["--fn", "-1"],
    "fn-nan": ["--fn", "nan"],
    "fn-not-a-number": ["--fn", "one"],
    "xi-zero": ["--xi", "0"],
    "xi-negative": ["--xi", "-0.2"],
}
KS_CASES = {  # commands with --ks/--bs
    "ks-negative": ["--ks", "-1", "--bs", "100"],
    "bs-zero": ["--ks", "10000", "--bs", "0"],
    "ks-without-bs": ["--ks", "10000"],
}
OUT_DIR_CASES = {  # commands whose --out is a folder
    "out-under-a-file": ["--out", "plain.txt/sub"],
    "out-is-a-file": ["--out", "plain.txt"],
    "out-not-empty": ["--out", "full"],
}
OPTIMIZE_CASES = {
    "pop-0": ["--pop", "0"],
    "pop-too-small": ["--pop", "3"],
    "pop-fractional": ["--pop", "10.5"],
    "generations-0": ["--generations", "0"],
    "generations-negative": ["--generations", "-3"],
    "fn-min-above-fn-max": ["--fn-min", "4", "--fn-max", "1"],
    "fn-min-equals-fn-max": ["--fn-min", "2", "--fn-max", "2"],
    "xi-min-above-xi-max": ["--xi-min", "0.9", "--xi-max", "0.1"],
    "fn-min-zero": ["--fn-min", "0"],
    "quantile-above-1": ["--statistic", "quantile", "--quantile", "1.5"],
    "bad-statistic": ["--statistic", "median"],
    "checkpoint-every-0": ["--checkpoint-every", "0"],
    "negative-ga-seed": ["--ga-seed", "-1"],
}

SPECIFIC = {
    "simulate": {
        **DESIGN_CASES, **KS_CASES, **OUT_DIR_CASES,
        "dt-too-coarse": ["--dt", "0.05"],
        "bad-iso-class": ["--iso-class", "Z"],
        "nan-road-k": ["--road-k", "nan"],
        "bad-comfort": ["--comfort", "loud"],
        "negative-settle-time": ["--transient", "discard", "--settle-time", "-1"],
    },
    "road": {
        "out-under-a-file": ["--out", "plain.txt/road.csv"],
        "out-exists": ["--out", "exists.csv"],
        "plot-exists": ["--plot", "exists.png"],
        "psd-under-a-file": ["--psd", "plain.txt/psd.png"],
        "bad-iso-class": ["--iso-class", "B", "Q"],
        "road-k-nan": ["--road-k", "2", "nan"],
        "road-k-no-values": ["--road-k"],
        "out-is-a-folder": ["--out", "full", "--force"],
        "plot-is-a-folder": ["--plot", "empty", "--force"],
    },
    "sweep": {
        **DESIGN_CASES, **OUT_DIR_CASES, **VEHICLE_CASES,
        "speed-list-negative": ["--speed", "30", "-10"],
        "speed-range-reversed": ["--speed", "40:20:3"],
        "road-k-range-zero-count": ["--road-k", "1:3:0"],
        "bad-iso-class": ["--iso-class", "AB"],
    },
    "wheel-load": {
        **DESIGN_CASES, **KS_CASES, **VEHICLE_CASES,
        "two-designs": ["--fn", "1", "2"],
        "plot-missing": ["--plot"],
        "plot-exists": ["--plot", "exists.png"],
        "plot-under-a-file": ["--plot", "plain.txt/w.png"],
        "plot-is-a-folder": ["--plot", "empty", "--force"],
    },
    "response": {
        **DESIGN_CASES, **KS_CASES, **VEHICLE_CASES,
        "plot-exists": ["--plot", "exists.png"],
        "plot-under-a-file": ["--plot", "plain.txt/r.png"],
        "plot-is-a-folder": ["--plot", "empty", "--force"],
    },
    "optimize": {
        **OPTIMIZE_CASES, **OUT_DIR_CASES, **VEHICLE_CASES,
        "resume-not-an-output": ["--resume", "notopt"],
        "resume-missing-folder": ["--resume", "nowhere"],
        "resume-empty-folder": ["--resume", "empty"],
        "resume-other-out": ["--resume", "notopt", "--out", "elsewhere"],
        "vary-unknown-variable": ["--vary", "colour=1:2"],
        "vary-empty-box": ["--vary", "fn=4:1"],
        "vary-two-spellings": ["--vary", "fn=1:2", "ks=1000:2000"],
        "vary-negative-tyre-damping": ["--vary", "tyre_damping=-50:100"],
        "tyre-damping-with-zoh": ["--tyre-damping", "300", "--hold", "zoh"],
        "load-negative-tyre-damping": ["--load", "tyre_damping=0,-5"],
        "fixed-spring-two-values": ["--vary", "bs=100:5000", "--ks", "1000", "2000"],
        "one-objective": ["--objectives", "acc_rms"],
        "unknown-objective": ["--objectives", "acc_rms", "comfort"],
        "spectral-peak-objective": ["--objectives", "acc_rms", "travel_max", "--method",
                                    "spectral"],
        "constraint-without-operator": ["--constraint", "travel_max=0.08"],
        "constraint-unknown-metric": ["--constraint", "rattle<=0.08"],
        "load-unknown-parameter": ["--load", "colour=1,2"],
        "load-negative-mass": ["--load", "sprung_mass=250,-300"],
        "load-and-variable": ["--vary", "fn=1:4", "xi=0.1:0.9", "sprung_mass=200:300",
                              "--load", "sprung_mass=250,300"],
    },
    "reproduce": {
        **OPTIMIZE_CASES, **VEHICLE_CASES,
        "out-not-empty": ["--out", "full"],
        "out-under-a-file": ["--out", "plain.txt/paper"],
    },
    # config prints settings, after the same checks (cross-field ones too) as the others make
    "config": {**DESIGN_CASES, **VEHICLE_CASES, **OPTIMIZE_CASES},
}

CASES = []
for _command, _base in BASE.items():
    _table = {**SCALAR_CASES, **RUNTIME_CASES, **SPECIFIC[_command]}
    if _command == "road":  # the road command has no vehicle and no --method flag
        _table.pop("bad-choice")
    for _name, _tokens in _table.items():
        CASES.append(pytest.param(_base + _tokens, id=f"{_command}-{_name}"))

# Commands without a scenario: rerun, and the top level.
CASES += [
    pytest.param(["rerun", "notopt"], id="rerun-no-meta-json"),
    pytest.param(["rerun", "nowhere"], id="rerun-missing-folder"),
    pytest.param(["rerun", "meta_corrupt"], id="rerun-corrupt-meta-json"),
    pytest.param(["rerun", "meta_road"], id="rerun-not-rerunnable-command"),
    pytest.param(["rerun", "meta_bad_settings"], id="rerun-invalid-settings"),
    pytest.param(["rerun", "meta_unknown_key"], id="rerun-unknown-settings-key"),
    pytest.param(["rerun"], id="rerun-no-folder"),
    pytest.param(["rerun", "notopt", "--bogus"], id="rerun-unknown-flag"),
    pytest.param(["rerun", "notopt", "--out"], id="rerun-out-missing-value"),
    pytest.param(["frobnicate"], id="unknown-command"),
    pytest.param(["--speed", "30"], id="flag-without-command"),
]


def _write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


def _make_world(root: Path) -> None:
    """The files the cases refer to, all relative to the working directory ``root``."""
    _write(root / "plain.txt", "a regular file\n")
    _write(root / "full" / "keep.txt", "someone's results\n")
    _write(root / "notopt" / "notes.txt", "not an output of qcm-jax\n")
    (root / "empty").mkdir()
    _write(root / "exists.csv", "t,h\n")
    _write(root / "exists.png", "not really a png\n")
    _write(root / "unknown_key.toml", "[simulation]\nspeed = 30.0\nsped = 40.0\n")
    _write(root / "unknown_section.toml", "[vehicel]\nsprung_mass = 250.0\n")
    _write(root / "wrong_type.toml", '[simulation]\nspeed = "fast"\n')
    _write(root / "wrong_int.toml", "[simulation]\nseeds = 2.5\n")
    _write(root / "wrong_list.toml", '[design]\nfn = "1, 2"\n[sweep]\nxi = ["a"]\n')
    _write(root / "negative.toml", "[road]\nlength = -250.0\n")
    _write(root / "bad_syntax.toml", "[simulation\nspeed = 30\n")
    _write(root / "meta_corrupt" / "meta.json", '{"command_name": "simulate", "settings": ')
    _write(root / "meta_road" / "meta.json", json.dumps({"command_name": "road", "settings": {}}))
    bad = scenario.defaults()
    bad["simulation"]["speed"] = -30.0
    _write(root / "meta_bad_settings" / "meta.json",
           json.dumps({"command_name": "simulate", "settings": bad}))
    unknown = scenario.defaults()
    unknown["simulation"]["warp_speed"] = 9
    _write(root / "meta_unknown_key" / "meta.json",
           json.dumps({"command_name": "simulate", "settings": unknown}))


def _snapshot(root: Path) -> dict:
    """Every path under ``root`` with its content (files) or None (folders)."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for d in dirnames:
            out[os.path.relpath(os.path.join(dirpath, d), root)] = None
        for f in filenames:
            p = os.path.join(dirpath, f)
            with open(p, "rb") as handle:
                out[os.path.relpath(p, root)] = handle.read()
    return out


@pytest.fixture
def world(tmp_path, monkeypatch):
    _make_world(tmp_path)
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("QCM_JAX_DEVICES", raising=False)
    return tmp_path


def _check_one_error_line(code: int, out: str, err: str) -> None:
    assert "Traceback" not in err and "Traceback" not in out
    lines = err.splitlines()
    assert code == 2, f"exit status {code}, stderr: {err!r}"
    assert len(lines) == 1, f"expected one line on stderr, got {lines!r}"
    assert lines[0].startswith("qcm-jax: error: "), lines[0]
    assert len(lines[0]) > len("qcm-jax: error: ") + 5, "the message says nothing"
    assert out == "", f"nothing on stdout expected, got {out[:200]!r}"


def test_no_command_prints_the_usage_with_every_command(world, capsys):
    """A bare ``qcm-jax`` is not a mistake to report in one line: the user asks what it does."""
    before = _snapshot(world)
    assert cli.main([]) == 2  # still not a successful run, for scripts
    captured = capsys.readouterr()
    assert captured.out == "" and "Traceback" not in captured.err
    assert captured.err.startswith("usage: qcm-jax")
    for command in ("simulate", "road", "sweep", "wheel-load", "response", "optimize",
                    "reproduce", "rerun", "config"):
        assert f"\n    {command}" in captured.err, command
    assert "--version" in captured.err
    assert _snapshot(world) == before


@pytest.mark.parametrize("argv", CASES)
def test_wrong_invocation_exits_2_with_one_line_and_writes_nothing(argv, world, capsys):
    before = _snapshot(world)
    code = cli.main(argv)
    captured = capsys.readouterr()
    _check_one_error_line(code, captured.out, captured.err)
    assert _snapshot(world) == before, "the folder changed"


@pytest.mark.parametrize("argv, needle", [
    (["simulate", "--speed", "-30"], "speed"),
    (["simulate", "--fn", "4:1:5"], "4:1:5"),
    (["simulate", "--config", "unknown_key.toml"], "sped"),
    (["optimize", "--fn-min", "4", "--fn-max", "1"], "fn_m"),
    (["optimize", "--resume", "notopt"], "notopt"),
    (["rerun", "notopt"], "meta.json"),
    (["simulate", "--devices", "0"], "--devices"),
    (["simulate", "--out", "full"], "full"),
    (["config", "--devices", "0"], "--devices"),
    (["simulate", "--kernel", "turbo"], "--kernel"),
    (["sweep", "--kernel", "fast"], "--kernel"),
    (["wheel-load", "--plot", "plain.txt/w.png"], "plain.txt/w.png"),
    (["road", "--psd", "plain.txt/psd.png"], "plain.txt/psd.png"),
    (["road", "--out", "full", "--force"], "full"),
])
def test_the_error_line_names_what_is_wrong(argv, needle, world, capsys):
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err
    # and no flag that was not given (a --plot/--psd error must not speak of --out)
    given = {t for t in argv if t.startswith("--")}
    named = {w.strip(":,()'\"") for w in err.split() if w.startswith("--")}
    assert named <= given | {"--force", "--coordinator"}, (named - given, err)


# ---------------------------------------------------------------------------------------------
# The console script behaves the same (its own process: argparse exits, stderr, exit status)
# ---------------------------------------------------------------------------------------------


def _console_script() -> list[str]:
    script = Path(sys.executable).with_name("qcm-jax")
    return [str(script)] if script.exists() else [sys.executable, "-m", "qcm_jax"]


# One refused by the settings' validation, one by argparse (the in-process cases above check
# every command's messages; optimize's pop-0 among them).
CONSOLE_CASES = {
    "simulate-nan-speed": ["simulate", "--speed", "nan", "--out", "new"],
    "sweep-unknown-flag": ["sweep", "--bogus"],
}


@pytest.fixture(scope="module")
def console_runs(tmp_path_factory):
    """Each case in its own world, the processes at once (each mostly imports)."""
    env = {k: v for k, v in os.environ.items() if k != "QCM_JAX_DEVICES"}
    started = {}
    for name, tokens in CONSOLE_CASES.items():
        root = tmp_path_factory.mktemp(name)
        _make_world(root)
        started[name] = (root, _snapshot(root), subprocess.Popen(
            _console_script() + tokens, cwd=root, env=env, stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, text=True))
    runs = {}
    try:
        for name, (root, before, proc) in started.items():
            out, err = proc.communicate(timeout=120)
            runs[name] = (proc.returncode, out, err, before, _snapshot(root))
    finally:
        for _, _, proc in started.values():
            if proc.poll() is None:
                proc.kill()
    return runs


@pytest.mark.parametrize("name", list(CONSOLE_CASES))
def test_console_script_gives_the_same_one_line_error(name, console_runs):
    code, out, err, before, after = console_runs[name]
    _check_one_error_line(code, out, err)
    assert after == before


def test_a_bad_kernel_variable_is_one_line_too(world, capsys, monkeypatch):
    monkeypatch.setenv("QCM_JAX_KERNEL", "quick")
    before = _snapshot(world)
    assert cli.main(BASE["simulate"] + ["--out", "new"]) == 2
    captured = capsys.readouterr()
    _check_one_error_line(2, captured.out, captured.err)
    assert "QCM_JAX_KERNEL = 'quick'" in captured.err
    assert _snapshot(world) == before


def test_kernel_flag_lasts_one_command(world, monkeypatch):
    monkeypatch.delenv("QCM_JAX_KERNEL", raising=False)
    assert cli.main(BASE["simulate"] + ["--kernel", "scan"]) == 0
    assert "QCM_JAX_KERNEL" not in os.environ


def test_a_bad_thread_count_is_one_line(world, capsys, monkeypatch):
    monkeypatch.setenv("QCM_JAX_THREADS", "many")
    assert cli.main(BASE["simulate"] + ["--kernel", "scan", "--out", "new"]) == 2
    captured = capsys.readouterr()
    _check_one_error_line(2, captured.out, captured.err)
    assert "QCM_JAX_THREADS = 'many'" in captured.err
