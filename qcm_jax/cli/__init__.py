"""The ``qcm-jax`` command line: parse, validate, delegate, write.

Every command follows the same path: flags (and an optional ``--config`` TOML file) become one
settings dict (:mod:`qcm_jax.scenario`), everything is validated before any computation or
file, the work is delegated to the library, and outputs are written atomically. A mistake gives
one line on stderr and exit status 2; nothing is written. Anything else that goes wrong is a bug
in qcm-jax, not the user's mistake: it is reported as an internal error, one line, exit status 1
(``--debug`` or ``QCM_JAX_DEBUG=1`` adds the traceback).
"""

from __future__ import annotations

import argparse
import atexit
import functools
import gc
import os
import sys
import traceback

from qcm_jax import native
from qcm_jax.checkpoints import CheckpointError
from qcm_jax.files import OutputError, OutputExistsError
from qcm_jax.metadata import project_version
from qcm_jax.errors import InputError
from qcm_jax.cli._args import (
    _DESIGN,
    _OPTIMIZE,
    _SCENARIO_FLAGS,
    _SINGLE_ROAD,
    _SWEEP_AXES,
    PROG,
    _add_flags,
    _common,
    _compilation_cache,
    _Parser,
    _runtime_flags,
    _setup_runtime,
)
from qcm_jax.cli._commands import (
    _cmd_config,
    _cmd_optimize,
    _cmd_reproduce,
    _cmd_rerun,
    _cmd_response,
    _cmd_road,
    _cmd_simulate,
    _cmd_sweep,
    _cmd_wheel_load,
)

__all__ = ["main", "build_parser"]

ENV_DEBUG = "QCM_JAX_DEBUG"
# The user's mistakes: one line, exit 2. An unusable output folder (files.OutputError) is an
# InputError; a corrupt checkpoint (CheckpointError) a ValueError of its own, about what the user
# pointed us at.
_INPUT_ERRORS = (InputError, CheckpointError)


def _in_flags(exc: Exception) -> str:
    """The message of a bad input, in the command line's words where the library names a
    parameter (an output folder: ``--out`` and ``--force``)."""
    if isinstance(exc, OutputError) and exc.parameter == "out":
        hint = " (use --force to overwrite)" if isinstance(exc, OutputExistsError) else ""
        return f"--out {exc.path}: {exc.reason}{hint}"
    return str(exc)


# ---------------------------------------------------------------------------------------------
# Parser and entry point
# ---------------------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog=PROG, description="Quarter-car suspension simulation and "
                     "optimization in JAX (reproduces and extends the paper's study).")
    parser.add_argument("--version", action="version",
                        version=f"%(prog)s {project_version()}")  # as meta.json records it
    parser.add_argument("--debug", action="store_true",
                        help=f"print the traceback of an internal error (env {ENV_DEBUG}=1)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    p = sub.add_parser("simulate", help="RMS comfort and safety of designs on random roads")
    _add_flags(p, _SCENARIO_FLAGS + _SINGLE_ROAD + _DESIGN)
    _common(p)
    p.add_argument("--json", action="store_true", help="print one JSON document")
    p.set_defaults(handler=_cmd_simulate)

    p = sub.add_parser("road", help="describe (IRI, ISO 8608), write or plot road profiles")
    _add_flags(p, [f for f in _SCENARIO_FLAGS if f[1] in ("road", "simulation")])
    p.add_argument("--speed", dest="opt_speed", metavar="V", help="speed, m/s (30)")
    p.add_argument("--road-k", dest="opt_road_k", nargs="+", metavar="K",
                   help="one or more K values (2)")
    p.add_argument("--iso-class", dest="opt_iso_class", nargs="+", metavar="C",
                   help="ISO 8608 classes A–H instead of K")
    _common(p, out="FILE.csv")
    p.add_argument("--plot", metavar="FILE.png", help="draw the profiles (paper Fig. 5)")
    p.add_argument("--psd", metavar="FILE.png", help="draw periodograms vs ISO 8608 lines")
    p.add_argument("--json", action="store_true",
                   help="print the descriptors (IRI, ISO 8608 fit) as one JSON document")
    p.set_defaults(handler=_cmd_road)

    p = sub.add_parser("sweep", help="grids of designs × speeds × roads over many road seeds")
    _add_flags(p, _SCENARIO_FLAGS + _SWEEP_AXES)
    p.add_argument("--iso-class", dest="opt_iso_class", nargs="+", metavar="C",
                   help="ISO 8608 classes instead of --road-k")
    _common(p)
    p.add_argument("--no-figures", action="store_true", help="skip all figures")
    p.add_argument("--resume", metavar="DIR", help="finish a sweep killed while writing DIR")
    p.add_argument("--checkpoint-every", metavar="N",
                   help="simulations per checkpointed block (default: ~2^34 time steps' worth)")
    p.set_defaults(handler=_cmd_sweep)

    for name, handler, help_ in (
        ("wheel-load", _cmd_wheel_load, "draw F_wheel(t) of one design (paper Fig. 1)"),
        ("response", _cmd_response, "draw |H| of acceleration and tyre force vs frequency"),
    ):
        p = sub.add_parser(name, help=help_)
        _add_flags(p, _SCENARIO_FLAGS + _SINGLE_ROAD + _DESIGN)
        _common(p, out=None)
        p.add_argument("--plot", metavar="FILE.png", required=True, help="the figure to write")
        p.add_argument("--force", action="store_true", help="overwrite an existing figure")
        p.set_defaults(handler=handler)

    p = sub.add_parser("optimize", help="NSGA-II over (f_ns, ξ_s) or any design variables: "
                       "Pareto front, Table 5")
    _add_flags(p, _SCENARIO_FLAGS + _SINGLE_ROAD + _DESIGN + _OPTIMIZE)
    _common(p)
    p.add_argument("--resume", metavar="DIR", help="continue an interrupted run in DIR")
    p.add_argument("--allow-other-version", action="store_true",
                   help="let --resume continue a run made by another qcm-jax version")
    p.add_argument("--constrained", action="store_true",
                   help="require acc < 0.315 m/s² and F_dyn < the safety limit "
                        "(25 %% of F_stat: 625 N for the paper's vehicle)")
    p.add_argument("--no-polish", action="store_true", help="skip the gradient polish")
    p.add_argument("--no-grid", action="store_true", help="skip the reference grid sweep")
    p.add_argument("--no-figures", action="store_true", help="skip all figures")
    p.set_defaults(handler=_cmd_optimize)

    p = sub.add_parser("reproduce", help="the paper end to end: Figs. 5-8, Table 5, report.md")
    _add_flags(p, _SCENARIO_FLAGS + _SINGLE_ROAD + _OPTIMIZE)
    _common(p, out=None)
    p.add_argument("--out", metavar="DIR", default="out/paper", help="output folder (out/paper)")
    p.add_argument("--force", action="store_true", help="allow an existing non-empty --out")
    p.set_defaults(handler=_cmd_reproduce)

    p = sub.add_parser("rerun", help="run again what made DIR (from its meta.json)")
    p.add_argument("dir", metavar="DIR", help="an output folder of simulate/sweep/optimize/…")
    p.add_argument("--out", metavar="NEW", help="where to write (default DIR_rerun)")
    p.add_argument("--force", action="store_true", help="allow an existing non-empty NEW")
    p.set_defaults(handler=_cmd_rerun)

    p = sub.add_parser("config", help="print the effective settings as TOML")
    _add_flags(p, _SCENARIO_FLAGS + _SINGLE_ROAD + _DESIGN + _OPTIMIZE)
    _common(p, out=None)
    p.add_argument("--show", action="store_true", help="print the settings (the default)")
    p.set_defaults(handler=_cmd_config)
    for p in sub.choices.values():  # `qcm-jax reproduce ... --debug` as well as before it
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                       help=argparse.SUPPRESS)
    return parser


@functools.cache
def _skip_final_collection() -> None:
    """At interpreter exit, freeze the garbage collector's objects instead of collecting them:
    one full collection of what JAX and XLA leave behind takes ~0.25 s on this 2-core machine
    (measured: ``gc.collect()`` after a sweep, 117k objects), and interpreter shutdown runs
    one (0.3-0.6 s from ``main``'s return to the process's end, 0.15 s with this), for
    memory the process returns anyway. A process that lives on is not affected until it
    exits."""
    atexit.register(gc.freeze)


def main(argv=None) -> int:
    """Entry point of ``qcm-jax``; returns the exit status."""
    _skip_final_collection()
    argv = sys.argv[1:] if argv is None else list(argv)
    kernel_env = os.environ.get(native.ENV_KERNEL)  # --kernel sets it for this command only
    parser = build_parser()
    if not argv:  # what a user expects from a bare command: the usage and the commands
        parser.print_help(sys.stderr)
        return 2
    try:
        args = parser.parse_args(argv)
        if args.command == "config":
            _runtime_flags(args)  # checked like every command's, but nothing is started
        else:
            _setup_runtime(args)
            _compilation_cache()
        return int(args.handler(args) or 0)
    except _INPUT_ERRORS as exc:  # bad input of any kind: one line, exit 2
        message = " ".join(_in_flags(exc).split())
        print(f"{PROG}: error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130
    except OSError as exc:  # disk full, permissions at write time
        print(f"{PROG}: error: {exc.strerror or exc}: {exc.filename or ''}".rstrip(": "),
              file=sys.stderr)
        return 1
    except Exception as exc:  # a bug, not the user's mistake: say so, exit 1
        if "--debug" in argv or os.environ.get(ENV_DEBUG, "") not in ("", "0"):
            traceback.print_exc()
        message = " ".join(f"{type(exc).__name__}: {exc}".split())
        print(f"{PROG}: internal error (a bug in qcm-jax, not in your input): {message:.300}; "
              f"--debug or {ENV_DEBUG}=1 prints the traceback", file=sys.stderr)
        return 1
    finally:
        if kernel_env is None:
            os.environ.pop(native.ENV_KERNEL, None)
        else:
            os.environ[native.ENV_KERNEL] = kernel_env


if __name__ == "__main__":
    sys.exit(main())
