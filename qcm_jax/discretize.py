"""Exact discretization of a linear time-invariant system by the matrix exponential.

With the road height known only at the samples t_k = k·dt, two exact readings exist:

* first-order hold (FOH, the default): h is piecewise linear between samples. This is what
  MATLAB's and scipy's ``lsim`` do. Integrating ẋ = A x + B u with u linear on [t_k, t_k+1]
  gives x_{k+1} = A_d x_k + B_0 u_k + B_1 u_{k+1}, read off one exponential of the block matrix

        [[A·dt, B·dt, 0],
         [0,    0,    I],      → expm → [[A_d, Γ_1, Γ_2], ...],
         [0,    0,    0]]

  with B_1 = Γ_2 and B_0 = Γ_1 − Γ_2 (the construction scipy.signal.lsim uses).
* zero-order hold (ZOH): h is constant on [t_k, t_k+1): x_{k+1} = A_d x_k + Γ_1 u_k.

No Euler or Runge–Kutta approximation is involved: for an input that really is piecewise linear
(or constant) the recurrence is exact to rounding.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

__all__ = ["Discrete", "discretize", "HOLDS"]

HOLDS = ("foh", "zoh")


class Discrete(NamedTuple):
    """x_{k+1} = a x_k + b0 u_k + b1 u_{k+1}; shapes ``(..., n, n)``, ``(..., n, m)`` twice."""

    a: jax.Array
    b0: jax.Array
    b1: jax.Array


def discretize(A, B, dt: float, hold: str = "foh") -> Discrete:
    """Exact discrete-time matrices for ẋ = A x + B u sampled every ``dt`` seconds.

    Args:
        A: ``(..., n, n)`` state matrix (batched over leading axes).
        B: ``(..., n, m)`` input matrix.
        dt: sample interval in s (a Python float: it fixes no shape but is not traced).
        hold: ``"foh"`` (input linear between samples) or ``"zoh"`` (input held constant).

    Returns:
        :class:`Discrete` with ``b1 = 0`` for ZOH. Computed in the dtype of ``A``.
    """
    if hold not in HOLDS:
        raise ValueError(f"hold = {hold!r}: expected one of {', '.join(HOLDS)}")
    A = jnp.asarray(A)
    B = jnp.asarray(B, dtype=A.dtype)
    n, m = A.shape[-1], B.shape[-1]
    batch = A.shape[:-2]
    size = n + 2 * m
    block = jnp.zeros(batch + (size, size), A.dtype)
    block = block.at[..., :n, :n].set(A * dt)
    block = block.at[..., :n, n : n + m].set(B * dt)
    block = block.at[..., n : n + m, n + m :].set(jnp.eye(m, dtype=A.dtype))
    flat = block.reshape((-1, size, size))
    expo = jax.vmap(jax.scipy.linalg.expm)(flat).reshape(batch + (size, size))
    a = expo[..., :n, :n]
    gamma1 = expo[..., :n, n : n + m]
    gamma2 = expo[..., :n, n + m :]
    if hold == "zoh":
        return Discrete(a, gamma1, jnp.zeros_like(gamma2))
    return Discrete(a, gamma1 - gamma2, gamma2)
