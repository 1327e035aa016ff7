"""Per-seed hypervolume and min f1 of ours on a suite problem (OSY by default), JSON lines.

python benchmarks/osy_seeds.py MODE FIRST_SEED END_SEED OUT.jsonl [PROBLEM]; MODE: default,
pm, refill (the default with refill_duplicates=True), reserve (the default with
infeasible_reserve=0.1), old (the default without the bound snapping of constrained problems:
the default before 2026-12-15 17:30 UTC) or a mutation name. The variants of
benchmarks/README.md's OSY sections are chosen by QCM_NSGA_EXP (e.g.
QCM_NSGA_EXP=resk=10,snap=2,snapx=1) once results/nsga2_osy_variants.patch is applied to a
checkout of 7785c0c (the code before the reserve and the snapping).
"""
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_nsga2 as b  # noqa: E402

from qcm_jax import nsga2  # noqa: E402
from qcm_jax.nsga2 import _problems as problems  # noqa: E402

mode, lo, hi, out = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
name = sys.argv[5] if len(sys.argv) > 5 else "osy"
p = problems.SUITE[name]
kwargs = {} if mode == "default" else {"mutation": "polynomial" if mode == "pm" else mode}
if mode == "refill":
    kwargs = {"refill_duplicates": True}
if mode == "reserve":
    kwargs = {"infeasible_reserve": 0.1}
if mode == "old":
    kwargs = {"infeasible_reserve": 0.0, "snap_extremes": False}
with open(out, "a") as fh:
    for s in range(lo, hi):
        t = time.perf_counter()
        r = nsga2.minimize(p.objective, p.lower, p.upper, pop_size=100,
                           n_generations=p.n_generations, seed=s, constraints=p.constraints,
                           **kwargs)
        hv = b.suite_hypervolume(r.f, p.ref_point)
        fh.write(json.dumps(dict(seed=s, hv=hv, f1min=float(np.min(r.f[:, 0])),
                                 s_=time.perf_counter() - t)) + "\n")
        fh.flush()
