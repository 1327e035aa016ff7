"""Load cases: one design judged under several conditions (laden, empty, faster, rougher).

A load case is a small set of changes to a scenario: a vehicle parameter (the car empty or
laden), the road's roughness K, or the speed. A *case grid* is the product of a few lists,
e.g. ``sprung_mass = 250, 300, 350`` × ``speed = 20, 30, 40`` is 9 cases; the first value of
each list makes the *nominal* case (where f_ns and ξ_s of a design are reported). The paper's
Table 5 is such a grid, written out: the normal condition, K = 2 at 40 m/s and K = 3 at 40 m/s
(:data:`qcm_jax.selection.CONDITIONS`).

A statistic over roads × cases turns a design's metrics into one number per metric: the mean,
a quantile, or the worst case (``max``). The same cases are evaluated two ways that give the
same numbers (to rounding): :func:`evaluate` on the host (:func:`qcm_jax.simulate` once per
case) and inside the optimizer's compiled objective (``qcm_jax.optimize``), where the cases
are lanes of the one kernel call per distinct speed.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from qcm_jax.types import Metrics, Scenario

__all__ = ["PARAMETERS", "STATISTICS", "parse_load", "case_grid", "case_scenario",
           "validate_cases", "evaluate", "reduce"]

VEHICLE_PARAMETERS = ("sprung_mass", "unsprung_mass", "tyre_stiffness", "tyre_damping")
PARAMETERS = VEHICLE_PARAMETERS + ("speed", "road_k")
UNITS = {"sprung_mass": "kg", "unsprung_mass": "kg", "tyre_stiffness": "N/m",
         "tyre_damping": "N·s/m", "speed": "m/s",
         "road_k": "-"}
STATISTICS = ("mean", "quantile", "max")


def parse_load(text: str) -> tuple[str, tuple[float, ...]]:
    """``"sprung_mass=250,300,350"`` → ``("sprung_mass", (250.0, 300.0, 350.0))``."""
    name, sep, values = str(text).partition("=")
    name = name.strip().replace("-", "_")
    if not sep or name not in PARAMETERS:
        raise ValueError(f"load = {text!r}: expected NAME=V1,V2,... with NAME one of "
                         f"{', '.join(PARAMETERS)}")
    try:
        numbers = tuple(float(v) for v in values.replace(" ", ",").split(",") if v)
    except ValueError:
        raise ValueError(f"load = {text!r}: expected NAME=V1,V2,... with numbers") from None
    if not numbers:
        raise ValueError(f"load = {text!r}: no values given")
    return name, numbers


def validate_cases(cases: tuple) -> None:
    """``ValueError`` naming the parameter for values no scenario can take."""
    seen = set()
    for name, values in cases:
        if name not in PARAMETERS:
            raise ValueError(f"load {name}: unknown parameter; expected one of "
                             f"{', '.join(PARAMETERS)}")
        if name in seen:
            raise ValueError(f"load {name}: given twice (give all its values in one list)")
        seen.add(name)
        for v in values:
            if not math.isfinite(v):
                raise ValueError(f"load {name}={v}: expected finite numbers")
            if name == "road_k" and not -10 <= v <= 20:
                raise ValueError(f"load road_k={v:g}: expected K in [-10, 20]")
            if name == "tyre_damping" and v < 0:
                raise ValueError(f"load {name}={v:g}: expected numbers >= 0 ({UNITS[name]})")
            if name not in ("road_k", "tyre_damping") and v <= 0:
                raise ValueError(f"load {name}={v:g}: expected numbers > 0 ({UNITS[name]})")


def case_grid(cases: tuple) -> list[dict]:
    """Every combination of the cases' values, the nominal (all first values) first.

    ``cases`` is ``((name, (v1, v2, ...)), ...)``; ``()`` gives one empty case (the scenario
    itself). The last parameter varies fastest.
    """
    names = [c[0] for c in cases]
    return [dict(zip(names, combo)) for combo in itertools.product(*(c[1] for c in cases))]


def case_scenario(base: Scenario, case: dict) -> Scenario:
    """``base`` with one case's changes (a K replaces an ISO class)."""
    vehicle = base.vehicle._replace(**{k: v for k, v in case.items() if k in VEHICLE_PARAMETERS})
    road = base.road
    if "road_k" in case:
        road = road._replace(k=float(case["road_k"]), iso_class=None)
    speed = float(case["speed"]) if "speed" in case else base.speed
    return base._replace(vehicle=vehicle, road=road, speed=speed)


def evaluate(base: Scenario, k_s, b_s, seeds, cases, *, vehicle=None, method="time",
             dtype=np.float32) -> Metrics:
    """Metrics of designs under every case: fields ``(n_cases, n_seeds, n_designs)``.

    Args:
        k_s, b_s: ``(n,)`` the designs' hardware, N/m and N·s/m.
        cases: a :func:`case_grid` list (dicts), or the ``((name, values), ...)`` it is made of.
        vehicle: optional :class:`~qcm_jax.types.Vehicle` whose fields are ``(n,)`` arrays (each
            design its own vehicle, e.g. when a mass is a design variable); a case's vehicle
            parameter replaces the design's.
    """
    from qcm_jax.simulate import simulate

    grid = cases if cases and isinstance(cases[0], dict) else case_grid(tuple(cases))
    base = base if vehicle is None else base._replace(vehicle=vehicle)
    per_case = [simulate(case_scenario(base, case), k_s, b_s, seeds, method=method,
                         dtype=dtype) for case in grid]
    return Metrics(*(np.stack([np.asarray(getattr(m, f)) for m in per_case])
                     for f in Metrics._fields))


def reduce(values, statistic: str, quantile: float = 0.9, *, xp=np):
    """The statistic over the leading axis: ``values (n, ...)`` → ``(...)``.

    ``mean``, ``quantile`` (``xp.quantile``'s linear interpolation, as numpy's) or ``max``
    (the worst case). One value is returned as it is for every statistic.
    """
    if values.shape[0] == 1 or statistic == "mean":
        return xp.mean(values, axis=0)
    if statistic == "max":
        return xp.max(values, axis=0)
    if statistic == "quantile":
        return xp.quantile(values, quantile, axis=0)
    raise ValueError(f"statistic = {statistic!r}: expected one of {', '.join(STATISTICS)}")
