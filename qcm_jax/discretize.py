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

The exponential itself is :func:`expm`: scaling and squaring with a degree-18 Taylor polynomial,
written for batches of small matrices (the batch is the vectorized axis). It is as accurate as
``jax.scipy.linalg.expm`` (tested against ``scipy.linalg.expm``) and ~10× faster on batches of
designs, where JAX's evaluates all of its Padé branches and uses XLA's slow batched small dots.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from qcm_jax.types import HOLDS, LANES

__all__ = ["Discrete", "discretize", "expm", "HOLDS"]

# Taylor degree 18 on ‖X‖₁ ≤ 1: the remainder Σ_{k>18} 1/k! ≈ 8e-18 is below float64's
# half-ulp; evaluated Paterson–Stockmeyer style in 7 products (X², X³, X⁴, then Horner in X⁴).
_DEGREE = 18
_THETA = 1.0
_TAYLOR = [1.0 / math.factorial(k) for k in range(_DEGREE + 1)]
MAX_SQUARINGS = 16  # as jax.scipy.linalg.expm: ‖X‖₁ up to 65,536, NaN beyond
_LANES = LANES  # batches are padded to whole SIMD vectors: every matrix takes the same code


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
    expo = expm(block)
    a = expo[..., :n, :n]
    gamma1 = expo[..., :n, n : n + m]
    gamma2 = expo[..., :n, n + m :]
    if hold == "zoh":
        return Discrete(a, gamma1, jnp.zeros_like(gamma2))
    return Discrete(a, gamma1 - gamma2, gamma2)


def _matmul(X, Y):
    """Products of ``(n, n, B)`` stacks, the batch last (elementwise: XLA vectorizes over B)."""
    out = X[:, 0:1] * Y[0:1]
    for k in range(1, X.shape[1]):
        out = out + X[:, k : k + 1] * Y[k : k + 1]
    return out


def expm(M):
    """Matrix exponential of ``(..., n, n)`` matrices (batched over the leading axes).

    Scaling and squaring: X = M / 2^s with s = max(0, ⌈log₂ ‖M‖₁⌉) per matrix (an exact power
    of two), e^X from its degree-18 Taylor polynomial, then s squarings. Each matrix's result
    depends only on that matrix, never on the batch it is in (squarings are masked per matrix;
    a step is skipped only when no matrix needs it). Matrices needing more than
    ``MAX_SQUARINGS`` squarings give NaN, as ``jax.scipy.linalg.expm`` does.
    """
    M = jnp.asarray(M)
    batch, n = M.shape[:-2], M.shape[-1]
    flat = M.reshape((-1, n, n))
    count = flat.shape[0]
    pad = -count % _LANES
    if pad:
        flat = jnp.concatenate([flat, jnp.zeros((pad, n, n), flat.dtype)])
    X = jnp.moveaxis(flat, 0, -1)  # (n, n, B)
    norm = jnp.max(jnp.sum(jnp.abs(X), axis=0), axis=0)
    s = jnp.maximum(jnp.ceil(jnp.log2(norm / _THETA)), 0.0)
    X = X * jnp.exp2(-s)
    eye = jnp.broadcast_to(jnp.eye(n, dtype=X.dtype)[:, :, None], X.shape)
    # X² and X⁴ by two squarings in a loop, which also hands X back: every later product reads
    # X and X² from buffers (fused, each read recomputed X² or the scaling's exp2).
    _, (P, P2) = lax.scan(lambda P, _: (_matmul(P, P), (P, _matmul(P, P))), X, None, length=2)
    X, X2, X4 = P[0], P2[0], P2[1]
    powers = [eye, X, X2, _matmul(X2, X)]

    def block(j):  # Σ_i c_{4j+i} X^i, i < 4
        terms = [_TAYLOR[4 * j + i] * powers[i] for i in range(4) if 4 * j + i <= _DEGREE]
        total = terms[0]
        for t in terms[1:]:
            total = total + t
        return total

    # Horner in X⁴ as a loop: each step's R is a buffer. Unrolled, XLA fused every step into
    # the next and recomputed the previous R for each of its n reads (14 × 14 blocks, the W_k
    # system: 89 against 12 ms a 1,024 batch; 6 × 6: 2.0 against 1.5 ms). The same operations
    # in the same order; where XLA had contracted a product and a sum differently, an element
    # can differ in its last bit (a few matrices in a hundred random ones with squarings).
    R, _ = lax.scan(lambda R, b: (_matmul(R, X4) + b, None), block(4),
                    jnp.stack([block(j) for j in (3, 2, 1, 0)]))

    def square(R, i):
        needed = i < s
        R = lax.cond(jnp.any(needed), lambda R: jnp.where(needed, _matmul(R, R), R),
                     lambda R: R, R)
        return R, None

    R, _ = lax.scan(square, R, jnp.arange(MAX_SQUARINGS, dtype=s.dtype))
    R = jnp.where(s > MAX_SQUARINGS, jnp.nan, R)
    return jnp.moveaxis(R, -1, 0)[:count].reshape(batch + (n, n))
