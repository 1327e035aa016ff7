"""The data of a simulation: vehicle, road, scenario, metrics and status codes.

Every type here is a pytree (a ``NamedTuple``), and every *physical* field is an ordinary
number or array: ``jax.jit``, ``jax.vmap``, ``jax.grad`` and ``jax.jvp`` go through them, and a
new mass, tyre stiffness, road roughness or time step never compiles anything new. Only what
fixes the shapes or the structure of the compiled program is static — the number of time
steps (which the road's length, the speed and ``dt`` determine, bucketed so that nearby values
share a program), the dtype, the hold, the comfort weighting on/off, the method and the
transient mode. :func:`qcm_jax.simulate.simulate` reads those from a scenario; the rest
travels as data.

The module knows no physics: it is the vocabulary that ``vehicle``, ``road``, ``simulate`` and
``spectral`` share, so none of them has to import another for a type.
"""

from __future__ import annotations

from typing import NamedTuple

import jax

__all__ = [
    "Vehicle",
    "RoadSpec",
    "Scenario",
    "Metrics",
    "STATUS_OK",
    "STATUS_NONFINITE",
    "HOLDS",
    "TRANSIENTS",
    "COMFORTS",
    "METHODS",
    "ISO_CLASSES",
    "LANES",
    "METRIC_NAMES",
]

STATUS_OK = 0
STATUS_NONFINITE = 1  # a NaN or inf appeared in the simulation
HOLDS = ("foh", "zoh")
TRANSIENTS = ("include", "discard")
COMFORTS = ("unweighted", "weighted")
METHODS = ("time", "spectral")
ISO_CLASSES = "ABCDEFGH"
# Simulations per SIMD vector (AVX-512 holds 16 float32): batches are padded to whole vectors,
# so every simulation takes the same instructions whatever the batch it is in.
LANES = 16


class Vehicle(NamedTuple):
    """Quarter-car parameters that are not design variables (paper Table 4).

    Each field is a number, or an array (all broadcastable with each other and with the
    designs) inside ``jax.vmap``/``jax.grad``.

    Attributes:
        sprung_mass: m_s, kg (a quarter of the body).
        unsprung_mass: m_p, kg (wheel, tyre, half-axle).
        tyre_stiffness: k_p, N/m.
        g: gravitational acceleration used for the static load, m/s². The paper's 625 N limit is
            25 % of m_s·g with g = 10 m/s².
        static_force: F_stat, N, the static wheel load used by the safety margin (eq. 3) and the
            lift-off test. ``None`` means the paper's choice m_s·g (the sprung weight only).
        tyre_damping: c_p, N·s/m, a damper in parallel with the tyre spring (the paper has
            none: 0). The tyre force is then k_p (h − z_p) + c_p (ḣ − ż_p).
    """

    sprung_mass: float = 250.0
    unsprung_mass: float = 40.0
    tyre_stiffness: float = 200_000.0
    g: float = 10.0
    static_force: float | None = None
    tyre_damping: float = 0.0

    @property
    def static_load(self):
        """F_stat in N (eq. 3): ``static_force`` or, by default, m_s·g as in the paper.

        A Python float for a vehicle of numbers, an array (traced or not) otherwise.
        """
        if self.static_force is not None:
            return _as_float(self.static_force)
        return _as_float(self.sprung_mass) * _as_float(self.g)


class RoadSpec(NamedTuple):
    """What makes a road: its roughness and its harmonics (paper §2.4, Table 4).

    ``k`` and ``n0`` only scale the amplitudes (they may be traced); ``length`` and ``n_max``
    fix the number of samples and harmonics, and ``iso_class`` replaces ``k`` (both static).

    Attributes:
        k: the eq. 15 class constant K (the paper uses 2 and 3). May be fractional.
        iso_class: an ISO 8608 letter A–H; when given it overrides ``k`` with the class's
            geometric-mean roughness (see :func:`qcm_jax.road.road_k`). ``None`` uses ``k``.
        length: nominal road length L in m (the road is rounded to whole samples).
        n_max: highest spatial frequency in cycles/m.
        n0: reference spatial frequency in cycles/m (ISO 8608: 0.1).
        waviness: ISO 8608's w in G_d(n) = G_d(n0)·(n/n0)^−w (the paper's eq. 15: 2). Data,
            like ``k`` and ``n0`` (may be traced; a new w compiles nothing).
        profile: a measured road (:class:`qcm_jax.profiles.RoadProfile`, static) that
            replaces the synthetic one: every seed drives it, and ``length`` is its length
            (:func:`qcm_jax.profiles.with_profile`). ``None``: eq. 15.
    """

    k: float = 2.0
    iso_class: str | None = None
    length: float = 250.0
    n_max: float = 4.0
    n0: float = 0.1
    waviness: float = 2.0
    profile: object = None


class Scenario(NamedTuple):
    """Everything but the design and the road seed that fixes a simulation's result.

    Attributes:
        vehicle: fixed quarter-car parameters (Table 4).
        road: road roughness and harmonics (eq. 15).
        speed: v in m/s (with ``road.length`` and ``dt`` it fixes the number of samples).
        dt: time step in s.
        hold: ``"foh"`` (road linear between samples, as ``lsim``) or ``"zoh"``.
        transient: ``"include"`` (statistics from t = 0, the car starting at rest as in the
            paper) or ``"discard"`` (statistics only after ``settle_time``).
        settle_time: s, discarded when ``transient == "discard"``.
        comfort: ``"unweighted"`` RMS z̈_s (the paper) or ``"weighted"`` by ISO 2631-1 W_k.
    """

    vehicle: Vehicle = Vehicle()
    road: RoadSpec = RoadSpec()
    speed: float = 30.0
    dt: float = 1e-3
    hold: str = "foh"
    transient: str = "include"
    settle_time: float = 2.0
    comfort: str = "unweighted"


class Metrics(NamedTuple):
    """Per-simulation results; every field has the batch's shape, ``(n_seeds, n_designs)``
    from :func:`qcm_jax.simulate.simulate`.

    Attributes:
        acc_rms: RMS sprung-mass acceleration z̈_s, m/s² (W_k-weighted when comfort = weighted).
        fdyn_rms: RMS dynamic tyre force F_dyn, N.
        travel_rms: RMS suspension travel z_s − z_p, m.
        fdyn_max: max |F_dyn| over the window, N (NaN from the spectral method).
        travel_max: max |z_s − z_p| over the window, m: the rattle space the suspension needs
            (NaN from the spectral method).
        liftoff_fraction: fraction of samples with F_stat + F_dyn < 0 (NaN from spectral).
        status: ``STATUS_OK`` or ``STATUS_NONFINITE`` (a NaN/inf appeared in the simulation).
    """

    acc_rms: jax.Array
    fdyn_rms: jax.Array
    travel_rms: jax.Array
    fdyn_max: jax.Array
    travel_max: jax.Array
    liftoff_fraction: jax.Array
    status: jax.Array


# The metrics of a simulation by name (every field but the status), in Metrics' order.
METRIC_NAMES = Metrics._fields[:-1]


def _as_float(x):
    """``float(x)`` for plain numbers (so printing and hashing stay simple), else ``x``."""
    return float(x) if isinstance(x, (int, float)) else x


def is_traced(*trees) -> bool:
    """Whether any leaf of ``trees`` is a JAX tracer (we are inside jit/vmap/grad)."""
    return any(isinstance(leaf, jax.core.Tracer) for tree in trees
               for leaf in jax.tree_util.tree_leaves(tree))
