"""Seconds to draw and save each figure the commands write, from the inputs they really pass.

Two steps, so that two versions of ``qcm_jax.plots`` can be timed on the very same inputs:

* ``--capture FILE.pkl`` runs, in this process, ``reproduce`` (small: ``--generations 20 --pop
  40 --seeds 8`` unless ``--full``), ``sweep`` (41 × 6 designs: Figs. 6–7 and the design maps),
  ``optimize`` of three objectives, ``wheel-load``, ``response`` and ``road``, with every
  ``qcm_jax.plots`` function the commands call wrapped so that its arguments are pickled
  (``sweep_figures``' generator too); nothing is timed.
* ``--replay FILE.pkl --png DIR`` draws every captured figure again and saves it with
  ``qcm_jax.files.save_figure`` (150 dpi PNG, into DIR, for a pixel comparison), ``--repeat``
  times; it prints one line per figure: the first call (one-time costs such as font loading
  fall on the first figures of a process), and the minimum over the repeats of build + save
  and of the save alone, in wall seconds and in this thread's CPU seconds (``thread_time``:
  less sensitive than the wall clock to other processes on a shared machine).

To time an older ``qcm_jax`` on the same inputs, put its source first on the path::

    git archive COMMIT qcm_jax | tar -x -C /tmp/old
    PYTHONPATH=/tmp/old python benchmarks/bench_figures.py --replay cap.pkl --png /tmp/png_old

``--compare DIR_A DIR_B`` prints, per PNG, the size of each and the share of pixels that differ.
"""

from __future__ import annotations

import argparse
import functools
import json
import pickle
import sys
import tempfile
import time
from pathlib import Path

from qcm_jax.files import save_figure

# The functions the commands call through the module ``qcm_jax.plots`` (attribute look-ups at
# call time, so wrapping the attribute sees every call).
CAPTURED = ("plot_road_sets", "plot_road_set_psds", "sweep_figures", "plot_pareto",
            "plot_history", "plot_objectives", "plot_wheel_load", "plot_design_responses")


def _commands(folder: Path, full: bool) -> list[tuple[str, list[str]]]:
    small = [] if full else ["--generations", "20", "--pop", "40", "--seeds", "8"]
    return [
        ("reproduce", ["reproduce", "--out", str(folder / "rep"), "--force", "--quiet", *small]),
        ("sweep", ["sweep", "--fn", *[f"{0.25 * i:g}" for i in range(1, 42)],
                   "--xi", "0.1", "0.2", "0.3", "0.5", "0.7", "0.9", "--seeds", "4",
                   "--out", str(folder / "sweep"), "--force", "--quiet"]),
        ("optimize3", ["optimize", "--objectives", "acc_rms", "fdyn_rms", "travel_rms",
                       "--generations", "10", "--pop", "40", "--seeds", "2", "--grid-fn", "30",
                       "--grid-xi", "20", "--out", str(folder / "opt3"), "--force", "--quiet"]),
        ("wheel-load", ["wheel-load", "--fn", "1.2", "--xi", "0.25",
                        "--plot", str(folder / "wheel.png"), "--force"]),
        ("response", ["response", "--fn", "1", "1.5", "--xi", "0.2", "0.4",
                      "--plot", str(folder / "response.png"), "--force"]),
        ("road", ["road", "--road-k", "2", "3", "--seeds", "3",
                  "--plot", str(folder / "road.png"), "--psd", str(folder / "road_psd.png"),
                  "--force"]),
    ]


def capture(path: Path, full: bool) -> None:
    from qcm_jax import plots
    from qcm_jax.cli import main

    calls: list[dict] = []
    command = [""]

    def wrap(name, fn):
        @functools.wraps(fn)
        def recorded(*args, **kwargs):
            calls.append({"command": command[0], "function": name, "args": args,
                          "kwargs": kwargs})
            return fn(*args, **kwargs)
        return recorded

    for name in CAPTURED:
        setattr(plots, name, wrap(name, getattr(plots, name)))
    with tempfile.TemporaryDirectory() as tmp:
        for label, argv in _commands(Path(tmp), full):
            command[0] = label
            code = main(argv)
            if code:
                raise SystemExit(f"{label}: exit {code}")
    path.write_bytes(pickle.dumps(calls))
    print(f"{len(calls)} figure calls from {len({c['command'] for c in calls})} commands "
          f"-> {path}")


def _figures(call):
    """``(name, build)`` pairs of one captured call; ``build()`` returns a new Figure."""
    from qcm_jax import plots

    fn = getattr(plots, call["function"])
    prefix = f"{call['command']}_"
    if call["function"] == "sweep_figures":
        names = [name for name, _ in fn(*call["args"], **call["kwargs"])]

        def nth(i):
            for j, (_, fig) in enumerate(fn(*call["args"], **call["kwargs"])):
                if j == i:
                    return fig
        return [(prefix + n, functools.partial(nth, i)) for i, n in enumerate(names)]
    short = call["function"].removeprefix("plot_")
    return [(f"{prefix}{short}.png", lambda: fn(*call["args"], **call["kwargs"]))]


def _timed(build, target):
    """(wall s, this thread's CPU s) of build + save, and of the save alone."""
    w0, c0 = time.perf_counter(), time.thread_time()
    fig = build()
    w1, c1 = time.perf_counter(), time.thread_time()
    save_figure(fig, target)
    w2, c2 = time.perf_counter(), time.thread_time()
    return w2 - w0, c2 - c0, w2 - w1, c2 - c1


def replay(path: Path, png: Path, repeat: int, as_json: Path | None) -> None:
    import os

    import matplotlib

    calls = pickle.loads(path.read_bytes())
    png.mkdir(parents=True, exist_ok=True)
    jobs = [job for call in calls for job in _figures(call)]
    rows = []
    print(f"{'figure':32s} {'first call':>19s}   {'min of %d, wall' % repeat:>21s}   "
          f"{'min of %d, CPU' % repeat:>20s}  PNG")
    for name, build in jobs:
        target = png / name
        first = _timed(build, target)
        runs = [_timed(build, target) for _ in range(repeat)]
        best = [min(r[i] for r in runs) for i in range(4)]
        size = target.stat().st_size
        rows.append({"figure": name, "first_s": first[0], "first_cpu_s": first[1],
                     "min_s": best[0], "min_cpu_s": best[1], "min_save_s": best[2],
                     "min_save_cpu_s": best[3], "bytes": size})
        print(f"{name:32s} {first[0]:6.3f} s (CPU {first[1]:5.3f})   {best[0]:6.3f} s "
              f"(save {best[2]:5.3f})   {best[1]:6.3f} s (save {best[3]:5.3f})  "
              f"{size / 1e3:6.1f} kB", flush=True)
    total = {k: sum(r[k] for r in rows) for k in ("first_s", "first_cpu_s", "min_s", "min_cpu_s")}
    print(f"{'sum':32s} {total['first_s']:6.3f} s (CPU {total['first_cpu_s']:5.3f})   "
          f"{total['min_s']:6.3f} s {'':12s} {total['min_cpu_s']:6.3f} s; load average "
          f"{os.getloadavg()[0]:.2f}; matplotlib {matplotlib.__version__}")
    if as_json:
        as_json.write_text(json.dumps({"figures": rows, "sum": total,
                                       "load_average": os.getloadavg()}, indent=1))


def compare(a: Path, b: Path) -> None:
    import numpy as np
    from PIL import Image

    for pa in sorted(a.glob("*.png")):
        pb = b / pa.name
        if not pb.exists():
            print(f"{pa.name}: missing in {b}")
            continue
        ia, ib = (np.asarray(Image.open(p).convert("RGB"), np.int16) for p in (pa, pb))
        if ia.shape != ib.shape:
            print(f"{pa.name}: size {ia.shape[1]}x{ia.shape[0]} vs {ib.shape[1]}x{ib.shape[0]}")
            continue
        diff = np.abs(ia - ib).max(axis=2)
        print(f"{pa.name:32s} {ia.shape[1]}x{ia.shape[0]}  {pa.stat().st_size / 1e3:6.1f} -> "
              f"{pb.stat().st_size / 1e3:6.1f} kB  pixels differing {np.mean(diff > 0):7.3%} "
              f"(> 64 levels: {np.mean(diff > 64):7.3%})")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--capture", type=Path, metavar="FILE.pkl")
    ap.add_argument("--full", action="store_true", help="capture reproduce at its defaults")
    ap.add_argument("--replay", type=Path, metavar="FILE.pkl")
    ap.add_argument("--png", type=Path, default=Path("figures_png"), metavar="DIR")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", type=Path, metavar="FILE.json")
    ap.add_argument("--compare", type=Path, nargs=2, metavar="DIR")
    args = ap.parse_args(argv)
    if args.capture:
        capture(args.capture, args.full)
    if args.replay:
        replay(args.replay, args.png, args.repeat, args.json)
    if args.compare:
        compare(*args.compare)
    if not (args.capture or args.replay or args.compare):
        ap.error("give --capture, --replay or --compare")


if __name__ == "__main__":
    sys.exit(main())
