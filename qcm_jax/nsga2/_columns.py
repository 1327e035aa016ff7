"""Row-wise `all` / `any` over the few columns of an (N, M) array, column by column.

XLA:CPU compiles a reduction over a short axis (M = 2 or 3 objectives) as a kernel of its own,
and a generation has a dozen of them (which rows are finite, which dominate); written as M - 1
elementwise `&` or `|`, they fuse with what makes and what reads them. Exact: booleans.
"""

from __future__ import annotations

import jax

__all__ = ["all_columns", "any_columns"]


def all_columns(x: jax.Array) -> jax.Array:
    """(N, M) bool -> (N,) bool: `jnp.all(x, axis=1)`."""
    out = x[:, 0]
    for m in range(1, x.shape[1]):
        out = out & x[:, m]
    return out


def any_columns(x: jax.Array) -> jax.Array:
    """(N, M) bool -> (N,) bool: `jnp.any(x, axis=1)`."""
    out = x[:, 0]
    for m in range(1, x.shape[1]):
        out = out | x[:, m]
    return out
