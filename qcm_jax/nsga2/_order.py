"""Stable sorting for NSGA-II, shaped for XLA:CPU.

A generation sorts about seven times, and at small populations those sorts are most of its
cost: XLA:CPU calls a compiled comparator for every comparison, ~25-50 µs per sort of 200
floats. Two things make a comparison cheaper, and neither changes the order:

* integer keys: a float maps to an int32 of the same order (the total order `jnp.sort` uses:
  -0.0 equals 0.0, every NaN equal and after +inf), so the comparator compares integers;
* one word per item: for N <= 1024, a key's top bits and the index share one uint32, and a
  single-array sort needs no payload (used where keys are random bits: ties are harmless).

Several independent sorts of the same length also share one call, sorting the rows of a
(k, N) array.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

__all__ = ["lexsort", "argsort_bits", "PACKED_MAX"]

# Up to this many items per row, `argsort_bits` packs key and index into one word.
PACKED_MAX = 1024


def _sortable(key: jax.Array) -> jax.Array:
    """Integer key with the order of `key` (floats: jnp.sort's total order; ints as they are)."""
    if not jnp.issubdtype(key.dtype, jnp.floating):
        return key
    key = jnp.where(key == 0, jnp.zeros_like(key), key)  # -0.0 -> 0.0
    key = jnp.where(jnp.isnan(key), jnp.full_like(key, jnp.nan), key)  # one NaN, positive
    signed = jnp.int32 if key.dtype.itemsize == 4 else jnp.int64
    bits = lax.bitcast_convert_type(key, signed)
    # Negative floats order backwards as integers: flip their magnitude bits.
    return jnp.where(bits < 0, bits ^ jnp.iinfo(signed).max, bits)


def lexsort(keys, axis: int = -1) -> jax.Array:
    """`jnp.lexsort(keys, axis)`, exactly (the last key is the primary one, stable), faster.

    Args:
        keys: sequence of arrays of one shape; floats and integers may be mixed.
        axis: the axis to sort along.

    Returns:
        int32 indices, the shape of the keys.
    """
    keys = [jnp.asarray(k) for k in keys]
    axis = axis % keys[0].ndim
    index = lax.broadcasted_iota(jnp.int32, keys[0].shape, axis)
    operands = [_sortable(k) for k in reversed(keys)] + [index]
    return lax.sort(operands, dimension=axis, num_keys=len(keys), is_stable=True)[-1]


def argsort_bits(keys: jax.Array) -> jax.Array:
    """Stable argsort of uint32 keys along the last axis, (..., N) -> (..., N) int32.

    For N <= PACKED_MAX the key's top 32 - ceil(log2 N) bits and the index share one uint32:
    the order is that of the truncated keys, ties (~N**2 / 2**23 likely per draw at N = 200,
    instead of ~N**2 / 2**33) kept in index order. For random keys both give a uniformly
    random permutation up to those ties; for hashes, a collision is only more likely.
    """
    n = keys.shape[-1]
    index = lax.broadcasted_iota(jnp.uint32, keys.shape, keys.ndim - 1)
    if n <= PACKED_MAX:
        shift = max(1, (n - 1).bit_length())
        packed = ((keys >> shift) << shift) | index
        order = lax.sort(packed, dimension=keys.ndim - 1) & jnp.uint32((1 << shift) - 1)
        return order.astype(jnp.int32)
    _, order = lax.sort((keys, index), dimension=keys.ndim - 1, num_keys=1)
    return order.astype(jnp.int32)
