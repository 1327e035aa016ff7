"""Flags, values and settings: how a command line becomes one validated settings dict."""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

import numpy as np

from qcm_jax.compilation_cache import DEFAULT_MAX_MB as CACHE_MAX_MB  # noqa: F401 (the bound)
from qcm_jax.errors import InputError, input_errors
from qcm_jax.types import ISO_CLASSES

PROG = "qcm-jax"


class UsageError(InputError):
    """A malformed command line."""


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors and no abbreviated flags: ``--k 3`` would otherwise be
    taken as ``--kernel 3`` (the only flag that starts so); an unknown flag is refused with
    the flags it may have meant."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message):  # one line, no usage block
        words = self.prog.split()
        raise UsageError(f"{words[-1]}: {message}" if len(words) > 1 else message)

    def parse_args(self, args=None, namespace=None):
        namespace, extras = self.parse_known_args(args, namespace)
        if extras:
            command = self._command_parser(namespace)
            hint = _did_you_mean(extras, command._option_string_actions if command else {})
            self.error(f"unrecognized arguments: {' '.join(extras)}{hint}")
        return namespace

    def _command_parser(self, namespace):
        for action in self._actions:
            if isinstance(action, argparse._SubParsersAction):
                return action.choices.get(getattr(namespace, action.dest, None))
        return self


def _did_you_mean(extras: list[str], options) -> str:
    """`` (did you mean --road-k?)`` for unknown flags close to known ones ("" if none)."""
    import difflib

    known = sorted(o for o in options if o.startswith("--"))
    hints = []
    for word in (e.split("=")[0] for e in extras if e.startswith("--")):
        name = word[2:]
        # flags it abbreviates (--gen: --generations), that have it as one of their
        # dash-separated parts (--k: --road-k), or are spelled alike (--gnerations)
        near = [o for o in known if name and o.startswith(word)]
        near += [o for o in known if name and name in o[2:].split("-")]
        near += difflib.get_close_matches(word, known, n=2, cutoff=0.75)
        hints += [o for o in dict.fromkeys(near) if o not in hints][:3]
    return f" (did you mean {' or '.join(hints)}?)" if hints else ""


# ---------------------------------------------------------------------------------------------
# Flags: each scenario flag names its (section, key) in the settings.
# ---------------------------------------------------------------------------------------------

# flag, section, key, kind, hint. The help a flag prints is its setting's (the schema's one
# line with units, qcm_jax.scenario.SCHEMA), the hint (how to write it on a command line) and
# the setting's default: each said once, where the setting is defined. The flags themselves are
# derived from the schema too (:func:`_flags`): a new setting is a new flag. Kinds: "scalar",
# "list" (numbers: 1 2 3 | 1,2,3 | start:stop:count), "strings" (words), "repeat" (words,
# repeatable).
_LIST = "; 1 2 | 1,2 | start:stop:count"


def _flags(section: str, *, skip: tuple = (), only: tuple | None = None, names=None,
           hints=None, repeat: tuple = ()) -> list[tuple]:
    """The flags of the settings of ``section`` (schema order): ``--`` and the key with dashes
    (``tyre_damping`` → ``--tyre-damping``) unless ``names`` gives another; the kind from the
    field's type (numbers lists: "list"; word lists: "strings", or "repeat" for ``repeat``).
    ``skip``: keys with flags of their own (booleans, --x64), or in another table."""
    from qcm_jax import scenario

    out = []
    for key, field in scenario.SCHEMA[section].items():
        if key in skip or (only is not None and key not in only) or field.kind == "bool":
            continue
        if field.kind in ("float_list", "int_list"):
            kind, hint = "list", _LIST
        elif field.kind == "str_list":
            kind, hint = ("repeat", "; repeatable") if key in repeat else ("strings", "")
        else:
            kind, hint = "scalar", ""
        flag = (names or {}).get(key, "--" + key.replace("_", "-"))
        out.append((flag, section, key, kind, hint + (hints or {}).get(key, "")))
    return out


_ROAD_NAMES = {"k": "--road-k", "file": "--road-file"}
_SCENARIO_FLAGS = (_flags("vehicle")
                   + _flags("road", skip=("k", "iso_class"), names=_ROAD_NAMES)
                   + _flags("simulation", skip=("speed",)))
_SINGLE_ROAD = (_flags("road", only=("k", "iso_class"), names=_ROAD_NAMES)
                + _flags("simulation", only=("speed",)))
_DESIGN = _flags("design")
_SWEEP_AXES = _flags("sweep")
_OPTIMIZE = _flags("optimize", names={"constraints": "--constraint"},
                   repeat=("constraints", "load"), hints={
                       "vary": "; e.g. --ks 16000 --vary bs=100:5000 (what is not varied: "
                               "--fn/--xi/--ks/--bs)"})


def _flag_help(section: str, key: str, hint: str) -> str:
    """A flag's help: its setting's line from the schema, the hint, the default."""
    from qcm_jax import scenario

    field = scenario.SCHEMA[section][key]
    default = field.default
    if isinstance(default, tuple):
        shown = ("none" if not default else " ".join(f"{v:g}" if isinstance(v, float) else v
                                                     for v in default)
                 if len(default) <= 6 else f"{len(default)} values, {default[0]:g} … "
                 f"{default[-1]:g}")
    elif isinstance(default, bool) or default == "":
        shown = None
    else:
        shown = f"{default:g}" if isinstance(default, float) else str(default)
    text = field.help + hint + (f" (default: {shown})" if shown is not None else "")
    return text.replace("%", "%%")  # argparse formats help strings


def _dest(flag: str) -> str:
    return "opt_" + flag.lstrip("-").replace("-", "_")


def _add_flags(parser, table) -> None:
    for flag, section, key, kind, hint in table:
        help_ = _flag_help(section, key, hint)
        if kind in ("list", "strings"):
            parser.add_argument(flag, dest=_dest(flag), nargs="+", metavar="V", help=help_)
        elif kind == "repeat":
            parser.add_argument(flag, dest=_dest(flag), action="extend", nargs="+",
                                metavar="V", help=help_)
        else:
            parser.add_argument(flag, dest=_dest(flag), metavar="V", help=help_)


def _parse_number(flag: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise UsageError(f"{flag} = {text!r}: expected a number") from None
    if not math.isfinite(value):
        raise UsageError(f"{flag} = {text!r}: expected a finite number")
    return value


def parse_values(flag: str, tokens) -> list[float]:
    """``["1", "2,3", "0:10:5"]`` → floats. ``a:b:n`` is n points from a to b inclusive."""
    out: list[float] = []
    for token in tokens:
        for part in str(token).split(","):
            part = part.strip()
            if not part:
                raise UsageError(f"{flag} = {token!r}: empty value in list")
            if ":" in part:
                pieces = part.split(":")
                if len(pieces) != 3:
                    raise UsageError(f"{flag} = {part!r}: a range is start:stop:count")
                start, stop = (_parse_number(flag, p) for p in pieces[:2])
                count_f = _parse_number(flag, pieces[2])
                if count_f != int(count_f) or count_f < 1:
                    raise UsageError(f"{flag} = {part!r}: the count must be an integer ≥ 1")
                count = int(count_f)
                if count > 1 and not stop > start:
                    raise UsageError(
                        f"{flag} = {part!r}: empty or reversed range (need start < stop)"
                    )
                if count > 10_000_000:
                    raise UsageError(f"{flag} = {part!r}: at most 10,000,000 points")
                out.extend(np.linspace(start, stop, count).round(12).tolist())
            else:
                out.append(_parse_number(flag, part))
    return out


def _convert(flag: str, text: str, field):
    if field.kind == "bool":
        return bool(text)
    if field.kind == "str":
        return str(text).upper() if field.choices and all(
            len(c) <= 1 for c in field.choices) else str(text)
    value = _parse_number(flag, text)
    if field.kind == "int":
        if value != int(value):
            raise UsageError(f"{flag} = {text!r}: expected an integer")
        return int(value)
    return value


@input_errors()  # the file's and the flags' values are checked here
def _settings(args, tables, base: dict | None = None) -> dict:
    """Settings from ``--config`` (or ``base``, or the paper's defaults) with the flags on top."""
    from qcm_jax import config, scenario

    preset = getattr(args, "preset_settings", None)
    if preset is not None:  # qcm-jax rerun: the settings recorded in meta.json, as they were
        return scenario.check(preset)
    if getattr(args, "config", None):
        settings = config.load_scenario(args.config, scenario.SCHEMA)
    elif base is not None:
        settings = base
    else:
        settings = scenario.defaults()
    overrides: dict = {}
    for table in tables:
        for flag, section, key, kind, _ in table:
            raw = getattr(args, _dest(flag), None)
            if raw is None:
                continue
            field = scenario.SCHEMA[section][key]
            if kind == "list":
                value = parse_values(flag, raw)
                if not value:
                    raise UsageError(f"{flag}: no values given")
            elif kind in ("strings", "repeat"):
                value = [str(v) for v in raw]
            else:
                value = _convert(flag, raw, field)
            overrides.setdefault(section, {})[key] = config.check_value(field, value, flag)
    if getattr(args, "x64", False):
        overrides.setdefault("simulation", {})["x64"] = True
    settings = config.merge(settings, overrides, schema=scenario.SCHEMA)
    # One road description at a time: --road-k given on the command line beats a file's class.
    if "k" in overrides.get("road", {}) and "iso_class" not in overrides.get("road", {}):
        settings["road"]["iso_class"] = ""
    if settings["road"]["file"] and getattr(args, "command", None) == "reproduce":
        raise UsageError("--road-file: reproduce runs the paper's synthetic roads; use "
                         "simulate, sweep or optimize with a measured road")
    scenario.check_road_file(settings)
    return settings


def _enable_x64(settings) -> np.dtype:
    import jax

    if settings["simulation"]["x64"]:
        jax.config.update("jax_enable_x64", True)
        return np.dtype(np.float64)
    return np.dtype(np.float32)


def _common(parser, *, out: str | None = "DIR") -> None:
    parser.add_argument("--config", metavar="FILE.toml", help="scenario file; flags override it")
    parser.add_argument("--x64", action="store_true", help="compute in float64")
    if out:
        parser.add_argument("--out", metavar=out, help="write the outputs here")
        parser.add_argument("--force", action="store_true",
                            help="allow writing into an existing non-empty --out")
    group = parser.add_argument_group("devices and processes (JAX's distributed runtime)")
    group.add_argument("--devices", metavar="N",
                       help="split the CPU into N XLA devices (default 1; env QCM_JAX_DEVICES);"
                            " results do not depend on it. See README: on CPU prefer processes")
    group.add_argument("--coordinator", metavar="HOST:PORT",
                       help="start jax.distributed with this coordinator (process 0's address)")
    group.add_argument("--num-processes", metavar="P", help="number of processes")
    group.add_argument("--process-id", metavar="I", help="this process's id in [0, P)")
    group.add_argument("--kernel", metavar="NAME",
                       help="time-domain kernel: auto (default; env QCM_JAX_KERNEL), native "
                            "(compiled CPU kernel, built on first use) or scan (lax.scan); "
                            "bit-identical results")
    parser.add_argument("--progress", action="store_true", default=None,
                        help="always show the progress bar (default: on a terminal)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar, no table")


def _whole(flag: str, text, minimum: int) -> int | None:
    if text is None:
        return None
    value = _parse_number(flag, text)
    if value != int(value) or value < minimum:
        raise UsageError(f"{flag} = {text!r}: expected a whole number ≥ {minimum}")
    return int(value)


@input_errors()  # native.check_environment's ValueError names a variable the user set
def _runtime_flags(args) -> tuple:
    """(processes, process id, coordinator, devices) from the flags, checked; starts nothing."""
    n_proc = _whole("--num-processes", getattr(args, "num_processes", None), 1)
    pid = _whole("--process-id", getattr(args, "process_id", None), 0)
    coordinator = getattr(args, "coordinator", None)
    if n_proc is not None and pid is not None and pid >= n_proc:
        raise UsageError(f"--process-id = {pid}: must be in [0, {n_proc}) for {n_proc} processes")
    if (n_proc is not None or pid is not None) and coordinator is None:
        raise UsageError("--num-processes/--process-id: need --coordinator HOST:PORT too")
    if coordinator is not None and (n_proc is None or pid is None):
        raise UsageError("--coordinator: needs --num-processes and --process-id")
    devices = _whole("--devices", getattr(args, "devices", None), 1)
    from qcm_jax import native

    kernel = getattr(args, "kernel", None)
    if kernel is not None and kernel not in native.KERNELS:
        raise UsageError(f"--kernel = {kernel!r}: expected one of {', '.join(native.KERNELS)}")
    if kernel is None:
        native.check_environment()
    else:
        native._threads_from_env()
    return n_proc, pid, coordinator, devices


@input_errors()  # distributed's ValueError: a device count, a coordinator the user gave
def _setup_runtime(args) -> None:
    """Devices and processes, before JAX computes anything (see :mod:`qcm_jax.distributed`)."""
    from qcm_jax import distributed

    n_proc, pid, coordinator, devices = _runtime_flags(args)
    if devices is None:
        devices = distributed.devices_from_env()
    if devices is not None:
        distributed.use_cpu_devices(devices)
    if coordinator is not None:
        distributed.initialize(coordinator, n_proc, pid)
    kernel = getattr(args, "kernel", None)
    if kernel is not None:
        from qcm_jax import native

        os.environ[native.ENV_KERNEL] = kernel  # every simulate/optimize call below reads it
        try:
            native.resolve(kernel)
        except ValueError as err:
            raise UsageError(f"--kernel = {kernel!r}: {str(err).split(': ', 1)[1]}") from None


def _compilation_cache() -> None:
    """JAX's persistent compilation cache (:func:`qcm_jax.compilation_cache.enable`), so a
    second cold start skips compiling; a bad ``QCM_JAX_CACHE_MAX_MB`` is a usage error."""
    from qcm_jax import compilation_cache

    try:
        compilation_cache.enable()
    except InputError as err:
        raise UsageError(str(err)) from None


def _writer() -> bool:
    from qcm_jax import distributed

    return distributed.is_writer()


def _progress_enabled(args):
    if getattr(args, "quiet", False):
        return False
    return True if getattr(args, "progress", None) else None


def _scenario_text(settings, scenario) -> str:
    from qcm_jax.road import road_k

    r = settings["road"]
    if r["file"]:  # a measured road: its file and length, no seeds
        return (f"road file {r['file']}, v = {scenario.speed:g} m/s, L = "
                f"{scenario.road.length:.6g} m, dt = {scenario.dt:g} s")
    road = f"ISO class {r['iso_class']}" if r["iso_class"] else f"K = {road_k(scenario.road):g}"
    if r["waviness"] != 2.0:
        road += f", w = {r['waviness']:g}"
    return (f"{road}, v = {scenario.speed:g} m/s, L = {r['length']:g} m, dt = {scenario.dt:g} s"
            f", {settings['simulation']['seeds']} road seed(s)")



def _check_out_file(path: str, force: bool) -> Path:
    """An output file may be written: its folder is writable, and it is new or --force."""
    from qcm_jax import files

    p = Path(path)
    if p.is_dir():
        raise UsageError(f"{path}: is a folder; expected a file name")
    if p.exists() and not force:
        raise UsageError(f"{path}: file exists (use --force to overwrite)")
    try:
        files.check_out_dir(p.parent if str(p.parent) else ".", force=True)
    except files.OutputError:
        raise UsageError(f"{path}: cannot write it, {p.parent} is not a writable folder"
                         ) from None
    return p


def _class_letters(args) -> list[str]:
    """``--iso-class`` letters (consumed from ``args``), validated; [] when not given."""
    if not getattr(args, "opt_iso_class", None):
        return []
    letters = [c.strip().upper() for t in args.opt_iso_class for c in t.split(",")]
    bad = [c for c in letters if len(c) != 1 or c not in ISO_CLASSES]
    if bad:
        raise UsageError(f"--iso-class = {bad[0]!r}: expected letters of A–H")
    args.opt_iso_class = None
    return letters


def _class_ks(args) -> list[float] | None:
    """``--iso-class`` letters as K values (the classes' geometric means), or None."""
    from qcm_jax.road import iso_class_psd, k_from_psd

    letters = _class_letters(args)
    return [float(k_from_psd(iso_class_psd(c)[1])) for c in letters] or None


def _settings_differences(a: dict, b: dict) -> list[str]:
    diffs = []
    for section in sorted(set(a) | set(b)):
        for key in sorted(set(a.get(section, {})) | set(b.get(section, {}))):
            va, vb = a.get(section, {}).get(key), b.get(section, {}).get(key)
            if va != vb:
                diffs.append(f"{section}.{key} = {vb!r} (the run has {va!r})")
    return diffs
