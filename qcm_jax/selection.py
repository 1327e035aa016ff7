"""Selection under severe conditions (the paper's Table 5) and the recommended design.

The paper re-checks its Pareto designs on a faster road (K = 2, v = 40 m/s) and on a faster and
rougher one (K = 3, v = 40 m/s), marks comfort with its indicators (none, *, **, ***) and safety
(> 625 N), and keeps the designs that hold up. We apply the same three filters in the paper's
order, and recommend, of the designs that pass them all, the one closest to comfortable in the
harshest condition:

1. comfortable (RMS z̈_s < 0.315 m/s²) in the normal condition;
2. comfortable at K = 2, v = 40 m/s;
3. safe (RMS F_dyn ≤ 625 N) at K = 3, v = 40 m/s;
4. the lowest RMS z̈_s at K = 3, v = 40 m/s.

A filter that would leave no design is skipped, and the rule text says so.
"""

from __future__ import annotations

import numpy as np

from qcm_jax import cases, criteria
from qcm_jax.simulate import Scenario

__all__ = ["CONDITIONS", "condition_scenario", "evaluate_conditions", "table5_columns",
           "recommend", "paper_table5", "paper_comparison_columns"]

# name, K, v (m/s); None keeps the base scenario's value (the paper's normal condition).
CONDITIONS = (("normal", None, None), ("k2_v40", 2.0, 40.0), ("k3_v40", 3.0, 40.0))
CONDITION_TEXT = {"normal": "normal condition", "k2_v40": "K = 2, v = 40 m/s",
                  "k3_v40": "K = 3, v = 40 m/s"}


def _case(name: str) -> dict:
    for cond, k, v in CONDITIONS:
        if cond == name:
            return {} if k is None else {"road_k": k, "speed": v}
    raise ValueError(f"condition = {name!r}: expected one of {[c[0] for c in CONDITIONS]}")


def condition_scenario(base: Scenario, name: str) -> Scenario:
    """The scenario of one of :data:`CONDITIONS` (a load case of K and speed)."""
    return cases.case_scenario(base, _case(name))


def evaluate_conditions(base: Scenario, k_s, b_s, seeds, *, method="time", dtype=np.float32,
                        vehicle=None):
    """``{condition: Metrics}`` of the designs in each condition, fields ``(n_seeds, n)``.

    The conditions are load cases (:func:`qcm_jax.cases.evaluate`); ``vehicle`` optionally
    gives each design its own vehicle (fields ``(n,)``).
    """
    names = [c[0] for c in CONDITIONS]
    m = cases.evaluate(base, k_s, b_s, seeds, [_case(n) for n in names], vehicle=vehicle,
                       method=method, dtype=dtype)
    return {n: type(m)(*(f[i] for f in m)) for i, n in enumerate(names)}


def _stage_and_rule(acc: dict, fdyn: dict, limit: float):
    """How many filters each design passes in order, and the filter list actually applied."""
    tests = [
        ("comfortable in the normal condition", acc["normal"] < criteria.COMFORT_LIMIT),
        ("comfortable at K = 2, v = 40 m/s", acc["k2_v40"] < criteria.COMFORT_LIMIT),
        (f"safe (F_dyn ≤ {_limit_text(limit)}) at K = 3, v = 40 m/s", fdyn["k3_v40"] <= limit),
    ]
    alive = np.ones(len(acc["normal"]), bool)
    stage = np.zeros(len(alive), int)
    applied = []
    for text, ok in tests:
        if not (alive & ok).any():
            applied.append(f"(skipped: no design is {text})")
            continue
        stage += alive & ok
        alive &= ok
        applied.append(text)
    return stage, alive, applied


def _limit_text(limit) -> str:
    return f"{limit:g} N" if np.ndim(limit) == 0 else "25 % of each design's F_stat"


def recommend(acc: dict, fdyn: dict, static_force: float):
    """(index of the recommended design, rank of every design (0 = best), rule text).

    ``acc`` and ``fdyn`` map condition names to ``(n,)`` statistics over the seeds.
    """
    limit = criteria.safety_limit(static_force)
    stage, alive, applied = _stage_and_rule(acc, fdyn, limit)
    harsh = np.where(np.isfinite(acc["k3_v40"]), acc["k3_v40"], np.inf)
    order = np.lexsort((harsh, -stage))
    rank = np.empty(len(order), int)
    rank[order] = np.arange(len(order))
    best = int(order[0])
    rule = ("sequential filters as in the paper: " + "; ".join(applied)
            + "; then the lowest RMS z̈_s at K = 3, v = 40 m/s")
    return best, rank, rule


def _seed_statistics(name: str, metrics) -> dict:
    """``acc_<name>, acc_sd_<name>, fdyn_<name>, fdyn_sd_<name>``: mean and sd over the seeds."""
    a = np.asarray(metrics.acc_rms, np.float64)
    f = np.asarray(metrics.fdyn_rms, np.float64)
    return {f"acc_{name}": a.mean(0), f"acc_sd_{name}": a.std(0),
            f"fdyn_{name}": f.mean(0), f"fdyn_sd_{name}": f.std(0)}


def table5_columns(fn, xi, k_s, b_s, evaluations: dict, static_force: float):
    """``table5.csv`` columns for designs and their :func:`evaluate_conditions` results."""
    limit = criteria.safety_limit(static_force)
    cols = {"n": np.arange(1, len(k_s) + 1), "f_ns": np.asarray(fn), "xi": np.asarray(xi),
            "k_s": np.asarray(k_s), "b_s": np.asarray(b_s)}
    acc, fdyn = {}, {}
    for name, m in evaluations.items():
        cols.update(_seed_statistics(name, m))
        acc[name], fdyn[name] = cols[f"acc_{name}"], cols[f"fdyn_{name}"]
        cols[f"comfort_{name}"] = criteria.comfort_indicator(acc[name])
        cols[f"unsafe_{name}"] = np.where(fdyn[name] > limit, "*", "")
    best, rank, rule = recommend(acc, fdyn, static_force)
    cols["rank"] = rank + 1
    cols["recommended"] = np.arange(len(k_s)) == best
    return cols, best, rule


def paper_table5() -> dict:
    """The paper's Table 5 (shipped as package data): columns by name, float arrays."""
    from importlib import resources

    text = resources.files("qcm_jax").joinpath("data/paper_table5.csv").read_text()
    lines = [ln for ln in text.splitlines() if ln and not ln.startswith("#")]
    names = lines[0].split(",")
    data = np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]])
    return {name: data[:, i] for i, name in enumerate(names)}


def paper_comparison_columns(evaluations: dict) -> dict:
    """``table5_paper.csv``: our mean ± sd beside the paper's values for its 21 designs."""
    paper = paper_table5()
    cols = {"n": paper["n"].astype(int), "k_s": paper["k_s"], "b_s": paper["b_s"]}
    for name, _, _ in CONDITIONS:
        cols.update(_seed_statistics(name, evaluations[name]))
        cols[f"paper_acc_{name}"] = paper[f"acc_{name}"]
        cols[f"paper_fdyn_{name}"] = paper[f"fdyn_{name}"]
    return cols
