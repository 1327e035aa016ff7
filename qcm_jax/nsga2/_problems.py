"""Test problems with known Pareto fronts: ZDT1-3 (Zitzler, Deb & Thiele 2000) and SRN.

Each objective maps (pop, n_var) to (pop, 2); the `*_front` functions sample the analytic
Pareto front as (n_points, 2) numpy arrays, sorted by f1.
"""

from __future__ import annotations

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
