"""Design spaces: which quantities an optimization varies, and the hardware a point stands for.

A design point ``x`` is a row of numbers, one per *design variable*, each in a box
``[lower, upper]``. The variables are named:

======================  ==========  ============================================================
name                    unit        what
======================  ==========  ============================================================
``fn``                  Hz          natural frequency f_ns of the sprung mass (eq. 14)
``xi``                  --          damping ratio ξ_s (eq. 14)
``ks``                  N/m         spring stiffness k_s
``bs``                  N·s/m       damper coefficient b_s
``sprung_mass``         kg          m_s
``unsprung_mass``       kg          m_p
``tyre_stiffness``      N/m         k_p
``tyre_damping``        N·s/m       c_p (≥ 0; the paper's tyre has none)
======================  ==========  ============================================================

(f_ns, ξ_s) and (k_s, b_s) are two spellings of the same suspension: a space varies at most one
spelling of the stiffness (``fn`` or ``ks``) and one of the damping (``xi`` or ``bs``); what
is not varied is *fixed* (``DesignSpace.fixed``), e.g. ``ks = 16000`` with ``bs`` varied is a
damper study. The hardware of a point is always (k_s, b_s) with its vehicle: f_ns and ξ_s are
converted by eq. 14 at the point's *nominal* sprung mass (its own when m_s is a variable, else
the nominal load case's, else the scenario's).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from qcm_jax.types import Vehicle
from qcm_jax.vehicle import frequency_ratio, stiffness_damping

__all__ = ["VARIABLES", "UNITS", "DesignSpace", "PAPER_SPACE", "space", "parse_vary",
           "validate_space", "vehicle_of", "hardware", "suspension_columns"]

STIFFNESS = ("fn", "ks")
DAMPING = ("xi", "bs")
VEHICLE_VARIABLES = ("sprung_mass", "unsprung_mass", "tyre_stiffness", "tyre_damping")
VARIABLES = STIFFNESS + DAMPING + VEHICLE_VARIABLES
UNITS = {"fn": "Hz", "xi": "-", "ks": "N/m", "bs": "N·s/m", "sprung_mass": "kg",
         "unsprung_mass": "kg", "tyre_stiffness": "N/m", "tyre_damping": "N·s/m"}


class DesignSpace(NamedTuple):
    """The variables of an optimization and the suspension values it does not vary.

    Attributes:
        variables: ``((name, lower, upper), ...)``, names from :data:`VARIABLES`, in the order
            of the columns of a design point.
        fixed: ``((name, value), ...)``: the stiffness (``fn`` or ``ks``) and damping (``xi`` or
            ``bs``) used when the space does not vary that part of the suspension. Entries for
            a varied part are ignored.
    """

    variables: tuple = (("fn", 1.0, 4.0), ("xi", 0.1, 0.9))
    fixed: tuple = (("fn", 1.0), ("xi", 0.2))

    @property
    def names(self) -> tuple:
        return tuple(v[0] for v in self.variables)

    @property
    def lower(self) -> np.ndarray:
        return np.array([v[1] for v in self.variables], np.float64)

    @property
    def upper(self) -> np.ndarray:
        return np.array([v[2] for v in self.variables], np.float64)

    def bounds(self, name: str) -> tuple[float, float]:
        """(lower, upper) of a variable."""
        for n, lo, hi in self.variables:
            if n == name:
                return lo, hi
        raise KeyError(name)


PAPER_SPACE = DesignSpace()  # eqs. 17–18: f_ns in [1, 4] Hz, ξ_s in [0.1, 0.9]


def space(variables, fixed=None) -> DesignSpace:
    """A :class:`DesignSpace` from mappings, e.g. ``space({"bs": (100, 5000)}, {"ks": 16000})``.

    Args:
        variables: ``{name: (lower, upper)}`` in column order.
        fixed: ``{name: value}`` for the suspension parts not varied (default f_ns = 1 Hz,
            ξ_s = 0.2 where needed).
    """
    fixed = dict(PAPER_SPACE.fixed) if fixed is None else dict(fixed)
    return DesignSpace(variables=tuple((str(n), float(lo), float(hi))
                                       for n, (lo, hi) in dict(variables).items()),
                       fixed=tuple((str(n), float(v)) for n, v in fixed.items()))


def parse_vary(text: str) -> tuple[str, float, float]:
    """``"bs=100:5000"`` → ``("bs", 100.0, 5000.0)``; ``ValueError`` naming what is wrong."""
    name, sep, rng = str(text).partition("=")
    name = name.strip().replace("-", "_")
    if not sep or name not in VARIABLES:
        raise ValueError(f"vary = {text!r}: expected NAME=LO:HI with NAME one of "
                         f"{', '.join(VARIABLES)}")
    lo, sep, hi = rng.partition(":")
    try:
        lo, hi = float(lo), float(hi)
    except ValueError:
        raise ValueError(f"vary = {text!r}: expected NAME=LO:HI with numbers LO < HI") from None
    if not sep:
        raise ValueError(f"vary = {text!r}: expected NAME=LO:HI with numbers LO < HI")
    return name, lo, hi


def validate_space(space: DesignSpace) -> None:
    """``ValueError`` naming the variable for anything that cannot be a design space."""
    names = space.names
    if not names:
        raise ValueError("vary: no design variables given")
    for name, lo, hi in space.variables:
        if name not in VARIABLES:
            raise ValueError(f"vary {name}: unknown variable; expected one of "
                             f"{', '.join(VARIABLES)}")
        if names.count(name) > 1:
            raise ValueError(f"vary {name}: given twice")
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ValueError(f"vary {name}={lo:g}:{hi:g}: the bounds must be finite numbers")
        minimum = 0.0 if name in ("ks", "bs", "tyre_damping") else None
        if (minimum is None and lo <= 0) or (minimum is not None and lo < minimum):
            what = ">= 0" if minimum is not None else "> 0"
            raise ValueError(f"vary {name}={lo:g}:{hi:g}: the lower bound must be {what}")
        if lo >= hi:
            raise ValueError(f"vary {name}={lo:g}:{hi:g}: the lower bound must be below the "
                             "upper")
    for part in (STIFFNESS, DAMPING):
        both = [n for n in part if n in names]
        if len(both) > 1:
            raise ValueError(f"vary: {both[0]} and {both[1]} are two spellings of the same "
                             "part of the suspension; vary one of them")
        if not both:
            given = [n for n, _ in space.fixed if n in part]
            if not given:
                raise ValueError(f"vary: the suspension's {'/'.join(part)} is neither varied "
                                 "nor fixed")
            value = dict(space.fixed)[given[0]]
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{given[0]} = {value:g}: the fixed suspension value must be "
                                 "a finite number >= 0")


def _column(space: DesignSpace, x, name: str):
    return x[:, space.names.index(name)]


def vehicle_of(space: DesignSpace, x, vehicle: Vehicle) -> Vehicle:
    """The vehicle of each design point: the varied vehicle fields from ``x (n, d)``, the rest
    from ``vehicle`` (numbers, or arrays broadcastable to ``(n,)``)."""
    changes = {name: _column(space, x, name) for name in VEHICLE_VARIABLES
               if name in space.names}
    return vehicle._replace(**changes)


def hardware(space: DesignSpace, x, nominal_sprung_mass):
    """The suspension hardware of design points: ``(k_s, b_s)``, each ``(n,)``.

    Args:
        x: ``(n, d)`` design points, columns in ``space.variables`` order (numpy or traced).
        nominal_sprung_mass: m_s (kg) at which f_ns and ξ_s are converted, a number or
            ``(n,)``; :func:`vehicle_of`'s when m_s is a variable.
    """
    names, fixed = space.names, dict(space.fixed)

    def part(spellings):
        for name in spellings:
            if name in names:
                return name, _column(space, x, name)
        for name in spellings:
            if name in fixed:
                return name, fixed[name]
        raise ValueError(f"the suspension's {'/'.join(spellings)} is neither varied nor fixed")

    stiff_name, stiff = part(STIFFNESS)
    damp_name, damp = part(DAMPING)
    m_s = nominal_sprung_mass
    if stiff_name == "fn" and damp_name == "xi":
        k_s, b_s = stiffness_damping(m_s, stiff, damp)
    elif stiff_name == "fn":
        k_s, b_s = stiffness_damping(m_s, stiff, 0.0)[0], damp
    else:  # k_s given; ξ_s (if that is the damping's spelling) becomes b_s = 2 ξ √(m_s k_s)
        k_s = stiff
        b_s = damp if damp_name == "bs" else 2.0 * damp * (m_s * k_s) ** 0.5
    shape = np.shape(x)[:1]
    return _broadcast(k_s, shape, x), _broadcast(b_s, shape, x)


def _broadcast(value, shape, like):
    """``value`` as an array of ``shape``, of ``like``'s array type (numpy or jax)."""
    if isinstance(like, np.ndarray):
        return np.broadcast_to(np.asarray(value, like.dtype), shape).copy()
    import jax.numpy as jnp

    return jnp.broadcast_to(jnp.asarray(value, like.dtype), shape)


def suspension_columns(k_s, b_s, sprung_mass) -> dict:
    """``f_ns, xi, k_s, b_s`` columns of designs given as hardware at a sprung mass (kg)."""
    k_s, b_s = np.asarray(k_s, np.float64), np.asarray(b_s, np.float64)
    fn, xi = frequency_ratio(np.asarray(sprung_mass, np.float64), k_s, b_s)
    return {"f_ns": np.asarray(fn), "xi": np.asarray(xi), "k_s": k_s, "b_s": b_s}
