"""Test problems with known Pareto fronts: ZDT1-4, ZDT6 (Zitzler, Deb & Thiele 2000), DTLZ1-4
(Deb, Thiele, Laumanns & Zitzler 2002), C2-DTLZ2 (Jain & Deb 2014) and the constrained SRN,
BNH, TNK and OSY.

Each objective maps (pop, n_var) to (pop, n_obj); each `*_constraints` to (pop, n_con), g <= 0
feasible. The formulas (constraint scaling included) are pymoo 0.6's, so that a violation
means the same to both (tests/test_nsga2_suite.py evaluates both on the same points). The
`*_front` functions sample analytic Pareto fronts as (n_points, 2) numpy arrays, sorted by f1.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "zdt1",
    "zdt2",
    "zdt3",
    "zdt_bounds",
    "zdt1_front",
    "zdt2_front",
    "zdt3_front",
    "srn",
    "srn_constraints",
    "SRN_LOWER",
    "SRN_UPPER",
    "srn_front",
    "zdt4",
    "zdt6",
    "zdt4_bounds",
    "dtlz1",
    "dtlz2",
    "dtlz3",
    "dtlz4",
    "c2dtlz2_constraints",
    "bnh",
    "bnh_constraints",
    "BNH_LOWER",
    "BNH_UPPER",
    "tnk",
    "tnk_constraints",
    "TNK_LOWER",
    "TNK_UPPER",
    "osy",
    "osy_constraints",
    "OSY_LOWER",
    "OSY_UPPER",
    "SuiteProblem",
    "SUITE",
]


def _zdt_g(x: jax.Array) -> jax.Array:
    return 1.0 + 9.0 * jnp.mean(x[:, 1:], axis=1)


def zdt1(x: jax.Array) -> jax.Array:
    """ZDT1: f1 = x1, f2 = g (1 - sqrt(f1 / g)); convex front f2 = 1 - sqrt(f1) at g = 1."""
    f1 = x[:, 0]
    g = _zdt_g(x)
    return jnp.stack([f1, g * (1.0 - jnp.sqrt(f1 / g))], axis=1)


def zdt2(x: jax.Array) -> jax.Array:
    """ZDT2: f2 = g (1 - (f1 / g)^2); concave front f2 = 1 - f1^2."""
    f1 = x[:, 0]
    g = _zdt_g(x)
    return jnp.stack([f1, g * (1.0 - (f1 / g) ** 2)], axis=1)


def zdt3(x: jax.Array) -> jax.Array:
    """ZDT3: f2 = g (1 - sqrt(f1/g) - f1/g sin(10 pi f1)); front in five disconnected pieces."""
    f1 = x[:, 0]
    g = _zdt_g(x)
    h = 1.0 - jnp.sqrt(f1 / g) - (f1 / g) * jnp.sin(10.0 * jnp.pi * f1)
    return jnp.stack([f1, g * h], axis=1)


def zdt_bounds(n_var: int = 30) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of ZDT1-3: every variable in [0, 1]."""
    return np.zeros(n_var), np.ones(n_var)


def zdt1_front(n_points: int = 1000) -> np.ndarray:
    f1 = np.linspace(0.0, 1.0, n_points)
    return np.stack([f1, 1.0 - np.sqrt(f1)], axis=1)


def zdt2_front(n_points: int = 1000) -> np.ndarray:
    f1 = np.linspace(0.0, 1.0, n_points)
    return np.stack([f1, 1.0 - f1**2], axis=1)


def zdt3_front(n_points: int = 10_000) -> np.ndarray:
    """The non-dominated part of the curve f2 = 1 - sqrt(f1) - f1 sin(10 pi f1), f1 in [0, 1]."""
    f1 = np.linspace(0.0, 1.0, n_points)
    f2 = 1.0 - np.sqrt(f1) - f1 * np.sin(10.0 * np.pi * f1)
    keep = f2 <= np.minimum.accumulate(f2)
    return np.stack([f1[keep], f2[keep]], axis=1)


SRN_LOWER = np.array([-20.0, -20.0])
SRN_UPPER = np.array([20.0, 20.0])


def srn(x: jax.Array) -> jax.Array:
    """SRN (Srinivas & Deb 1994): f1 = 2 + (x1-2)^2 + (x2-1)^2, f2 = 9 x1 - (x2-1)^2."""
    x1, x2 = x[:, 0], x[:, 1]
    return jnp.stack([2.0 + (x1 - 2.0) ** 2 + (x2 - 1.0) ** 2, 9.0 * x1 - (x2 - 1.0) ** 2], axis=1)


def srn_constraints(x: jax.Array) -> jax.Array:
    """SRN's constraints, g <= 0 feasible: x1^2 + x2^2 <= 225 and x1 - 3 x2 + 10 <= 0."""
    x1, x2 = x[:, 0], x[:, 1]
    return jnp.stack([x1**2 + x2**2 - 225.0, x1 - 3.0 * x2 + 10.0], axis=1)


def srn_front(n_points: int = 2000) -> np.ndarray:
    """SRN's Pareto front, by a dense non-dominated filter of the feasible set's candidates.

    f1 + f2 = 2 + (x1 - 2)^2 + 9 x1 does not depend on x2, so the segment x1 = -2.5 lies on the
    line f1 + f2 = -0.25 (the often quoted Pareto set); at the low-f1 end the front leaves the
    line along the active constraint x2 = (x1 + 10) / 3, and it ends on the circle. Candidates:
    an n_points^2 grid, that line, the constraint line and the circle, then the non-dominated
    ones are kept (numpy, independent of the optimizer).
    """
    t = np.linspace(-20.0, 20.0, n_points)
    g1, g2 = np.meshgrid(t, t)
    grid = np.stack([g1.ravel(), g2.ravel()], axis=1)
    theta = np.linspace(0.0, 2.0 * np.pi, 20 * n_points)
    circle = 15.0 * np.stack([np.cos(theta), np.sin(theta)], axis=1)
    s = np.linspace(-20.0, 20.0, 20 * n_points)
    on_g2 = np.stack([s, (s + 10.0) / 3.0], axis=1)
    on_line = np.stack([np.full_like(s, -2.5), s], axis=1)
    x = np.concatenate([grid, circle, on_g2, on_line])
    feasible = (x[:, 0] ** 2 + x[:, 1] ** 2 <= 225.0 + 1e-9) & (
        x[:, 0] - 3.0 * x[:, 1] + 10.0 <= 1e-9
    )
    x = x[feasible]
    f = np.stack(
        [2.0 + (x[:, 0] - 2.0) ** 2 + (x[:, 1] - 1.0) ** 2, 9.0 * x[:, 0] - (x[:, 1] - 1.0) ** 2],
        axis=1,
    )
    f = f[np.lexsort((f[:, 1], f[:, 0]))]
    keep = f[:, 1] < np.minimum.accumulate(np.concatenate([[np.inf], f[:-1, 1]]))
    return f[keep]


def zdt4(x: jax.Array) -> jax.Array:
    """ZDT4: ZDT1's front behind 21^9 local fronts, g = 1 + 10 (n - 1) + sum(x^2 - 10 cos 4pi x).
    """
    f1 = x[:, 0]
    rest = x[:, 1:]
    g = 1.0 + 10.0 * rest.shape[1] + jnp.sum(rest**2 - 10.0 * jnp.cos(4.0 * jnp.pi * rest), axis=1)
    return jnp.stack([f1, g * (1.0 - jnp.sqrt(f1 / g))], axis=1)


def zdt4_bounds(n_var: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of ZDT4: x1 in [0, 1], the others in [-5, 5]."""
    lower, upper = np.full(n_var, -5.0), np.full(n_var, 5.0)
    lower[0], upper[0] = 0.0, 1.0
    return lower, upper


def zdt6(x: jax.Array) -> jax.Array:
    """ZDT6: f1 = 1 - exp(-4 x1) sin^6(6 pi x1) (non-uniform), g = 1 + 9 mean(x_2..n)^0.25;
    concave front f2 = 1 - f1^2, f1 in [0.2808, 1]."""
    x1 = x[:, 0]
    f1 = 1.0 - jnp.exp(-4.0 * x1) * jnp.sin(6.0 * jnp.pi * x1) ** 6
    g = 1.0 + 9.0 * jnp.mean(x[:, 1:], axis=1) ** 0.25
    return jnp.stack([f1, g * (1.0 - (f1 / g) ** 2)], axis=1)


def _dtlz_g_multimodal(x_m: jax.Array) -> jax.Array:
    """DTLZ1/3's g: 100 (k + sum((x - 0.5)^2 - cos(20 pi (x - 0.5)))), 11^k - 1 local fronts."""
    d = x_m - 0.5
    return 100.0 * (x_m.shape[1] + jnp.sum(d**2 - jnp.cos(20.0 * jnp.pi * d), axis=1))


def _dtlz_sphere(x: jax.Array, g: jax.Array, n_obj: int, alpha: float = 1.0) -> jax.Array:
    """DTLZ2-4's objectives: f_i = (1 + g) prod_{j < M-i} cos(x_j^alpha pi/2) * sin(...)."""
    t = x[:, : n_obj - 1] ** alpha
    # cos(t pi/2) as sin((1 - t) pi/2): exactly 0 at t = 1. In float32, cos(pi/2) is -4.4e-8,
    # so a point on the bound x = 1 got f_1 = -4.4e-8 (1 + g), better the worse its g: such
    # points were never dominated, kept +inf crowding, and held DTLZ2's front 2-8 % below
    # pymoo's (float64) hypervolume, with either mutation.
    cos = jnp.sin(0.5 * jnp.pi * (1.0 - t))
    sin = jnp.sin(0.5 * jnp.pi * t)
    f = []
    for i in range(n_obj):
        term = jnp.prod(cos[:, : n_obj - 1 - i], axis=1)
        if i > 0:
            term = term * sin[:, n_obj - 1 - i]
        f.append((1.0 + g) * term)
    return jnp.stack(f, axis=1)


def dtlz1(x: jax.Array, n_obj: int = 3) -> jax.Array:
    """DTLZ1: linear front sum f = 0.5; f_i = 0.5 (1 + g) prod x_j (1 - x_{M-i}); n_var = M + 4."""
    g = _dtlz_g_multimodal(x[:, n_obj - 1 :])
    f = []
    for i in range(n_obj):
        term = 0.5 * (1.0 + g) * jnp.prod(x[:, : n_obj - 1 - i], axis=1)
        if i > 0:
            term = term * (1.0 - x[:, n_obj - 1 - i])
        f.append(term)
    return jnp.stack(f, axis=1)


def dtlz2(x: jax.Array, n_obj: int = 3) -> jax.Array:
    """DTLZ2: spherical front |f| = 1, g = sum (x_M - 0.5)^2; n_var = M + 9 (12 for 3 obj.)."""
    return _dtlz_sphere(x, jnp.sum((x[:, n_obj - 1 :] - 0.5) ** 2, axis=1), n_obj)


def dtlz3(x: jax.Array, n_obj: int = 3) -> jax.Array:
    """DTLZ3: DTLZ2's sphere behind DTLZ1's multimodal g."""
    return _dtlz_sphere(x, _dtlz_g_multimodal(x[:, n_obj - 1 :]), n_obj)


def dtlz4(x: jax.Array, n_obj: int = 3, alpha: float = 100.0) -> jax.Array:
    """DTLZ4: DTLZ2 with x_j^alpha (alpha = 100) for the angles, a biased density."""
    return _dtlz_sphere(x, jnp.sum((x[:, n_obj - 1 :] - 0.5) ** 2, axis=1), n_obj, alpha)


def c2dtlz2_constraints(x: jax.Array, n_obj: int = 3, radius: float = 0.4) -> jax.Array:
    """C2-DTLZ2 (Jain & Deb 2014): DTLZ2's front is feasible only within `radius` of one of
    its M corners or of its centre (1, ..., 1)/sqrt(M); (pop, 1), as pymoo's `constraint_c2`
    (radius 0.4 for 3 objectives)."""
    f = dtlz2(x, n_obj)
    total = jnp.sum(f**2, axis=1)
    near_corner = jnp.min((f - 1.0) ** 2 + (total[:, None] - f**2), axis=1) - radius**2
    near_centre = jnp.sum((f - 1.0 / np.sqrt(n_obj)) ** 2, axis=1) - radius**2
    return jnp.minimum(near_corner, near_centre)[:, None]


BNH_LOWER = np.array([0.0, 0.0])
BNH_UPPER = np.array([5.0, 3.0])


def bnh(x: jax.Array) -> jax.Array:
    """BNH (Binh & Korn 1997): f1 = 4 x1^2 + 4 x2^2, f2 = (x1 - 5)^2 + (x2 - 5)^2."""
    x1, x2 = x[:, 0], x[:, 1]
    return jnp.stack([4.0 * x1**2 + 4.0 * x2**2, (x1 - 5.0) ** 2 + (x2 - 5.0) ** 2], axis=1)


def bnh_constraints(x: jax.Array) -> jax.Array:
    """BNH's two constraints, scaled by 1/25 and 1/7.7 as in pymoo."""
    x1, x2 = x[:, 0], x[:, 1]
    g1 = ((x1 - 5.0) ** 2 + x2**2 - 25.0) / 25.0
    g2 = -((x1 - 8.0) ** 2 + (x2 + 3.0) ** 2 - 7.7) / 7.7
    return jnp.stack([g1, g2], axis=1)


TNK_LOWER = np.array([0.0, 1e-30])
TNK_UPPER = np.array([np.pi, np.pi])


def tnk(x: jax.Array) -> jax.Array:
    """TNK (Tanaka et al. 1995): f = x; the front is the wavy part of the constraint boundary."""
    return x[:, :2]


def tnk_constraints(x: jax.Array) -> jax.Array:
    """TNK's constraints as pymoo writes them (the second one doubled)."""
    x1, x2 = x[:, 0], x[:, 1]
    g1 = -(x1**2 + x2**2 - 1.0 - 0.1 * jnp.cos(16.0 * jnp.arctan(x1 / x2)))
    g2 = 2.0 * ((x1 - 0.5) ** 2 + (x2 - 0.5) ** 2) - 1.0
    return jnp.stack([g1, g2], axis=1)


OSY_LOWER = np.array([0.0, 0.0, 1.0, 0.0, 1.0, 0.0])
OSY_UPPER = np.array([10.0, 10.0, 5.0, 6.0, 5.0, 10.0])


def osy(x: jax.Array) -> jax.Array:
    """OSY (Osyczka & Kundu 1995): 6 variables; the front is five pieces of constraint edges."""
    f1 = -(
        25.0 * (x[:, 0] - 2.0) ** 2
        + (x[:, 1] - 2.0) ** 2
        + (x[:, 2] - 1.0) ** 2
        + (x[:, 3] - 4.0) ** 2
        + (x[:, 4] - 1.0) ** 2
    )
    return jnp.stack([f1, jnp.sum(x**2, axis=1)], axis=1)


def osy_constraints(x: jax.Array) -> jax.Array:
    """OSY's six constraints, each scaled to O(1) as in pymoo."""
    x1, x2, x3, x4, x5, x6 = (x[:, i] for i in range(6))
    g = jnp.stack(
        [
            (x1 + x2 - 2.0) / 2.0,
            (6.0 - x1 - x2) / 6.0,
            (2.0 - x2 + x1) / 2.0,
            (2.0 - x1 + 3.0 * x2) / 2.0,
            (4.0 - (x3 - 3.0) ** 2 - x4) / 4.0,
            ((x5 - 3.0) ** 2 + x6 - 4.0) / 4.0,
        ],
        axis=1,
    )
    return -g


class SuiteProblem(NamedTuple):
    """One problem of the peer suite (benchmarks/bench_nsga2.py, tests/test_nsga2_suite.py).

    Attributes:
        objective: (pop, n_var) -> (pop, n_obj).
        constraints: (pop, n_var) -> (pop, n_con), or None.
        lower, upper: (n_var,) bounds.
        n_generations: generations run by both optimizers (pop 100).
        ref_point: (n_obj,) hypervolume reference point: about 1.1 x the front's nadir.
        pymoo_name, pymoo_kwargs: `pymoo.problems.get_problem(name, **kwargs)`, the same problem.
    """

    objective: Callable[[jax.Array], jax.Array]
    constraints: Callable[[jax.Array], jax.Array] | None
    lower: np.ndarray
    upper: np.ndarray
    n_generations: int
    ref_point: tuple[float, ...]
    pymoo_name: str
    pymoo_kwargs: dict


def _suite() -> dict[str, SuiteProblem]:
    unit = zdt_bounds
    two, three = (1.1, 1.1), (1.1, 1.1, 1.1)
    return {
        "zdt1": SuiteProblem(zdt1, None, *unit(30), 200, two, "zdt1", {}),
        "zdt2": SuiteProblem(zdt2, None, *unit(30), 200, two, "zdt2", {}),
        "zdt3": SuiteProblem(zdt3, None, *unit(30), 200, two, "zdt3", {}),
        "zdt4": SuiteProblem(zdt4, None, *zdt4_bounds(10), 300, two, "zdt4", {}),
        "zdt6": SuiteProblem(zdt6, None, *unit(10), 300, two, "zdt6", {}),
        "dtlz1": SuiteProblem(dtlz1, None, *unit(7), 500, (0.55,) * 3, "dtlz1", {"n_var": 7}),
        "dtlz2": SuiteProblem(dtlz2, None, *unit(12), 250, three, "dtlz2", {"n_var": 12}),
        "dtlz3": SuiteProblem(dtlz3, None, *unit(12), 1000, three, "dtlz3", {"n_var": 12}),
        "dtlz4": SuiteProblem(dtlz4, None, *unit(12), 250, three, "dtlz4", {"n_var": 12}),
        "c2dtlz2": SuiteProblem(dtlz2, c2dtlz2_constraints, *unit(12), 250, three, "c2dtlz2",
                                {"n_var": 12}),
        "srn": SuiteProblem(srn, srn_constraints, SRN_LOWER, SRN_UPPER, 200, (245.0, 25.0),
                            "srn", {}),
        "bnh": SuiteProblem(bnh, bnh_constraints, BNH_LOWER, BNH_UPPER, 200, (150.0, 55.0),
                            "bnh", {}),
        "tnk": SuiteProblem(tnk, tnk_constraints, TNK_LOWER, TNK_UPPER, 200, (1.2, 1.2),
                            "tnk", {}),
        "osy": SuiteProblem(osy, osy_constraints, OSY_LOWER, OSY_UPPER, 200, (-40.0, 80.0),
                            "osy", {}),
    }


# The peer suite: ZDT1-4, ZDT6, DTLZ1-4 with 3 objectives, C2-DTLZ2 (3 objectives, one
# constraint) and the constrained SRN, BNH, TNK and OSY.
SUITE: dict[str, SuiteProblem] = _suite()
