"""The settings of a study: the schema of scenario files and flags, and what they build.

One nested dict ``{section: {key: value}}`` describes a run completely: it is what a TOML
scenario file holds (``--config``), what command-line flags override, what ``qcm-jax config
--show`` prints and what ``meta.json`` records, so ``qcm-jax rerun`` can rebuild the run from it.
This module owns the schema and turns settings into the physics objects.
"""

from __future__ import annotations

import numpy as np

from qcm_jax import profiles
from qcm_jax.cases import STATISTICS
from qcm_jax.config import Field, default_scenario, validate_scenario
from qcm_jax.design import PAPER_SPACE
from qcm_jax.errors import InputError
from qcm_jax.road import RoadSpec
from qcm_jax.simulate import Scenario
from qcm_jax.types import (COMFORTS, HOLDS, ISO_CLASSES, METHODS, METRIC_NAMES,
                           TRANSIENTS)
from qcm_jax.vehicle import Vehicle, stiffness_damping

__all__ = ["SCHEMA", "defaults", "build_scenario", "design_grid", "road_seeds", "check",
           "check_road_file"]

_CHOICES = {"method": METHODS, "hold": HOLDS, "transient": TRANSIENTS, "comfort": COMFORTS}

# The physical defaults are the library's own (the NamedTuples' defaults: Table 4, eq. 15), said
# once there; the schema adds what a settings file needs (bounds, help, seeds, grids).
_VEHICLE = Vehicle._field_defaults
_ROAD = RoadSpec._field_defaults
_SCENARIO = Scenario._field_defaults
_BOX = {name: (lo, hi) for name, lo, hi in PAPER_SPACE.variables}  # eqs. 17–18

SCHEMA = {
    "vehicle": {
        "sprung_mass": Field("float", _VEHICLE["sprung_mass"], "sprung mass m_s, kg (Table 4)",
                             gt=0),
        "unsprung_mass": Field("float", _VEHICLE["unsprung_mass"],
                               "unsprung mass m_p, kg (Table 4)", gt=0),
        "tyre_stiffness": Field("float", _VEHICLE["tyre_stiffness"],
                                "tyre stiffness k_p, N/m (Table 4)", gt=0),
        "tyre_damping": Field("float", _VEHICLE["tyre_damping"],
                              "tyre damping c_p, N·s/m (the paper's tyre: 0)", minimum=0),
        "g": Field("float", _VEHICLE["g"],
                   "gravity for the static load, m/s² (625 N = 25 % of m_s g)", gt=0),
        "static_force": Field(
            "float", 0.0, "static wheel load F_stat, N (eq. 3); 0 = m_s·g as in the paper",
            minimum=0,
        ),
    },
    "road": {
        "k": Field("float", _ROAD["k"],
                   "eq. 15 class constant K (Table 3; the paper uses 2 and 3)",
                   minimum=-10, maximum=20),
        "iso_class": Field("str", "", "ISO 8608 class A–H (geometric mean); empty = use k",
                           choices=("", *ISO_CLASSES)),
        "length": Field("float", _ROAD["length"], "road length L, m (Table 4)", gt=0),
        "n_max": Field("float", _ROAD["n_max"], "highest spatial frequency, cycles/m (§2.4)",
                       gt=0),
        "n0": Field("float", _ROAD["n0"], "reference spatial frequency n0, cycles/m (ISO 8608)",
                    gt=0),
        "waviness": Field("float", _ROAD["waviness"], "ISO 8608 waviness w: "
                          "G_d(n) = G_d(n0)(n/n0)^-w (eq. 15: 2)", minimum=0, maximum=10),
        "file": Field("str", "", "measured road: CSV (columns x, h in m) or .crg; replaces "
                      "the synthetic roads (empty = eq. 15)"),
        "crg_v": Field("float", 0.0, "lateral offset v of a .crg file's long section, m "
                       "(0 = reference line)", minimum=-1e6, maximum=1e6),
    },
    "simulation": {
        "speed": Field("float", _SCENARIO["speed"], "travel speed v, m/s (Table 4)", gt=0),
        "dt": Field("float", _SCENARIO["dt"], "time step, s", gt=0),
        "method": Field("str", "time", "time (exact simulation) or spectral (steady state)",
                        choices=_CHOICES["method"]),
        "hold": Field("str", _SCENARIO["hold"],
                      "road between samples: foh (linear, as lsim) or zoh",
                      choices=_CHOICES["hold"]),
        "transient": Field("str", _SCENARIO["transient"],
                           "include the start from rest, or discard it",
                           choices=_CHOICES["transient"]),
        "settle_time": Field("float", _SCENARIO["settle_time"],
                             "lead-in discarded when transient = discard, s",
                             minimum=0, maximum=3600),
        "seed": Field("int", 0, "first road seed S (roads S … S+N−1)", minimum=0,
                      maximum=2**32 - 1),
        "seeds": Field("int", 1, "number of road realizations N", minimum=1),
        "x64": Field("bool", False, "compute in float64 (default float32)"),
        "comfort": Field("str", _SCENARIO["comfort"],
                         "RMS z̈_s unweighted (paper) or ISO 2631 weighted",
                         choices=_CHOICES["comfort"]),
    },
    "design": {
        "fn": Field("float_list", [1.0], "natural frequencies f_ns, Hz (grid with xi)",
                    minimum=0),
        "xi": Field("float_list", [0.2], "damping ratios ξ_s (grid with fn)", gt=0),
        "ks": Field("float_list", [], "stiffness k_s, N/m (grid with bs; replaces fn/xi)",
                    minimum=0),
        "bs": Field("float_list", [], "damping b_s, N·s/m (grid with ks)", minimum=0),
    },
    "sweep": {
        "fn": Field("float_list", list(np.linspace(0.0, 10.0, 201).round(10)),
                    "grid of f_ns, Hz (Figs. 6–7: 0 … 10 Hz)", minimum=0),
        "xi": Field("float_list", [0.1, 0.3, 0.5, 0.7, 0.9], "grid of ξ_s (Figs. 6–7)", gt=0),
        "speed": Field("float_list", [], "grid of speeds, m/s; empty = simulation.speed", gt=0),
        "road_k": Field("float_list", [], "grid of K; empty = road.k / road.iso_class",
                        minimum=-10, maximum=20),
    },
    "optimize": {
        "pop": Field("int", 100, "NSGA-II population size", minimum=4),
        "generations": Field("int", 100, "NSGA-II generations", minimum=1),
        "ga_seed": Field("int", 0, "seed of the algorithm's own randomness", minimum=0,
                         maximum=2**32 - 1),
        "fn_min": Field("float", _BOX["fn"][0], "lower bound of f_ns, Hz (eq. 17)", gt=0),
        "fn_max": Field("float", _BOX["fn"][1], "upper bound of f_ns, Hz (eq. 17)", gt=0),
        "xi_min": Field("float", _BOX["xi"][0], "lower bound of ξ_s (eq. 18)", gt=0),
        "xi_max": Field("float", _BOX["xi"][1], "upper bound of ξ_s (eq. 18)", gt=0),
        "statistic": Field("str", "mean", "each metric over roads × load cases: mean, "
                           "quantile or max (the worst case)", choices=STATISTICS),
        "quantile": Field("float", 0.9, "quantile used when statistic = quantile",
                          gt=0, lt=1),
        "constrained": Field("bool", False, "require acc < 0.315 m/s² and F_dyn < 625 N"),
        "vary": Field("str_list", [], "design variables NAME=LO:HI (fn, xi, ks, bs, "
                      "sprung_mass, unsprung_mass, tyre_stiffness, tyre_damping); empty = fn "
                      "and xi in [fn_min, fn_max] × [xi_min, xi_max]"),
        "objectives": Field("str_list", ["acc_rms", "fdyn_rms"], "2 or 3 metrics to minimize",
                            choices=METRIC_NAMES),
        "constraints": Field("str_list", [], "METRIC<=VALUE or METRIC>=VALUE (SI units), "
                             "e.g. travel_max<=0.08"),
        "load": Field("str_list", [], "load cases NAME=V1,V2,... (sprung_mass, unsprung_mass, "
                      "tyre_stiffness, tyre_damping, speed, road_k); their grid, the first values "
                      "nominal"),
        "polish": Field("bool", True, "gradient polish of the Pareto set (kept if it dominates)"),
        "checkpoint_every": Field("int", 10, "generations between checkpoints", minimum=1),
        "grid_fn": Field("int", 300, "f_ns points of the reference grid sweep (0 = none)",
                         minimum=0, maximum=100000),
        "grid_xi": Field("int", 160, "ξ_s points of the reference grid sweep (0 = none)",
                         minimum=0, maximum=100000),
    },
}


def defaults() -> dict:
    """Every setting at its default: the paper's scenario."""
    return default_scenario(SCHEMA)


def check(settings: dict) -> dict:
    """Validate a settings dict (e.g. read back from meta.json) against the schema."""
    return validate_scenario(settings, SCHEMA, source="settings")


def check_road_file(settings: dict) -> None:
    """With a measured road (``road.file``) the settings that choose among synthetic roads
    mean nothing: more than one road seed, an ISO class, a grid of K, the spectral method
    (which needs eq. 15's harmonics) are refused in one line rather than ignored."""
    r, s = settings["road"], settings["simulation"]
    if not r["file"]:
        if r["crg_v"] != 0.0:
            raise InputError(f"--crg-v = {r['crg_v']:g}: a lateral offset needs a .crg "
                             "--road-file")
        return
    given = f"--road-file {r['file']}"
    if s["seeds"] > 1:
        raise InputError(f"--seeds = {s['seeds']}: {given} is one measured road, the same "
                         "for every seed; leave --seeds at 1")
    if r["iso_class"]:
        raise InputError(f"--iso-class = {r['iso_class']}: {given} replaces the synthetic "
                         "road; give one or the other")
    if settings.get("sweep", {}).get("road_k"):
        raise InputError(f"--road-k/--iso-class: {given} replaces the synthetic roads; a "
                         "grid of K values or ISO classes needs eq. 15 roads")
    if s["method"] == "spectral":
        raise InputError(f"--method spectral: needs eq. 15's harmonics; {given} runs with "
                         "--method time")


def build_scenario(settings: dict, *, speed: float | None = None, road_k: float | None = None):
    """The :class:`~qcm_jax.simulate.Scenario` described by ``settings``.

    ``speed`` and ``road_k`` override the settings (sweeps and severe conditions use them).
    """
    v, r, s = settings["vehicle"], settings["road"], settings["simulation"]
    vehicle = Vehicle(
        sprung_mass=v["sprung_mass"],
        unsprung_mass=v["unsprung_mass"],
        tyre_stiffness=v["tyre_stiffness"],
        tyre_damping=v["tyre_damping"],
        g=v["g"],
        static_force=v["static_force"] or None,
    )
    road = RoadSpec(
        k=float(r["k"] if road_k is None else road_k),
        iso_class=(r["iso_class"] or None) if road_k is None else None,
        length=r["length"],
        n_max=r["n_max"],
        n0=r["n0"],
        waviness=r["waviness"],
    )
    if r["file"]:  # a measured road replaces eq. 15 (InputError naming the file)
        road = profiles.with_profile(road, profiles.read_profile(r["file"], crg_v=r["crg_v"]))
    return Scenario(
        vehicle=vehicle,
        road=road,
        speed=float(s["speed"] if speed is None else speed),
        dt=s["dt"],
        hold=s["hold"],
        transient=s["transient"],
        settle_time=s["settle_time"],
        comfort=s["comfort"],
    )


def design_grid(settings: dict, section: str = "design"):
    """The designs of a section as flat arrays ``(f_ns, ξ_s, k_s, b_s)``, each ``(n,)``.

    ``fn × xi`` form a grid (fn varying slowest); in the design section, ``ks × bs`` replace
    them when given (ξ_s is then NaN where k_s = 0). At f_ns = 0 the suspension is absent
    (k_s = b_s = 0) whatever ξ_s says; the grid keeps ξ_s as its coordinate.
    """
    m_s = settings["vehicle"]["sprung_mass"]
    sec = settings[section]
    if section == "design" and (sec["ks"] or sec["bs"]):
        if not (sec["ks"] and sec["bs"]):
            missing = "bs" if sec["ks"] else "ks"
            other = "ks" if missing == "bs" else "bs"
            raise ValueError(f"--{missing}: needed together with --{other}")
        k, b = np.meshgrid(np.asarray(sec["ks"], float), np.asarray(sec["bs"], float),
                           indexing="ij")
        k, b = k.ravel(), b.ravel()
        fn = np.sqrt(k / m_s) / (2 * np.pi)
        with np.errstate(divide="ignore", invalid="ignore"):
            xi = np.where(k > 0, b / (2 * np.sqrt(m_s * k)), np.nan)
        return fn, xi, k, b
    f, x = np.meshgrid(np.asarray(sec["fn"], float), np.asarray(sec["xi"], float), indexing="ij")
    f, x = f.ravel(), x.ravel()
    k, b = stiffness_damping(m_s, f, x)
    return f, x, k, b


def road_seeds(settings: dict) -> np.ndarray:
    """Road seeds S … S+N−1 from ``simulation.seed`` and ``simulation.seeds``."""
    s = settings["simulation"]
    return np.arange(s["seed"], s["seed"] + s["seeds"], dtype=np.int64)
