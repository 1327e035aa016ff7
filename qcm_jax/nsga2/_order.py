"""Stable sorting for NSGA-II, shaped for XLA:CPU.

A generation sorts about seven times, and those sorts were most of its cost: XLA:CPU sorts
several arrays together (keys and an index) by calling a compiled comparator for every
comparison, ~20-50 µs per sort of 200 items and ~1-3 ms per sort of 2,000, while a sort of a
single uint32 array takes its fast built-in path (~3 µs and ~35 µs). So every sort here is a
sort of one uint32 array:

* `lexsort`: an LSD radix sort whose digit sorts are XLA's. The keys' bits are laid end to
  end (the primary key on top) and cut into digits as wide as the positions leave room for:
  each pass sorts (digit << p | position) words, p = ceil(log2 N) bits, whose low bits then
  say where each item came from. Two float32 keys of 200 items take 3 passes of 24-bit
  digits (16-bit digits took 4); a front index declared to fit in 8 bits (`bits=`) adds 8
  bits, not 32. Each pass is a sort, a gather of the digit and one of the order (the first
  pass needs neither), and the kernels XLA:CPU compiles for them were a large share of a
  generation's compile time. Exactly `jnp.lexsort` (stable, the total order `jnp.sort` uses
  for floats: -0.0 equals 0.0, every NaN equal and after +inf) for up to 65,536 items (above
  that, one multi-array sort);
* `argsort_bits`, for random keys: for N <= 1024, a key's top bits and the index share one
  uint32, one pass (ties between equal top bits kept in index order, harmless for random keys).

Several independent sorts of the same length also share one call, sorting the rows of a
(k, N) array. With two objectives one (f1, f2) sort of a generation's parents and offspring
(`pair_order`) also gives the survivors' order (`subset_order`, one pass). A pop-100 ZDT1
generation now sorts 11 times (radix passes included), where it sorted 20 times.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from ._columns import any_columns

__all__ = ["lexsort", "argsort_bits", "PairOrder", "pair_order", "subset_order", "PACKED_MAX",
           "RADIX_MAX"]

# Up to this many items per row, `argsort_bits` packs key and index into one word.
PACKED_MAX = 1024
# Up to this many items per row, sorts run as radix passes of 16-bit digits and positions.
RADIX_MAX = 1 << 16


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


def _unsigned(key: jax.Array) -> jax.Array:
    """uint32 (or uint64 for 64-bit keys) with the order of `key` (floats as `_sortable`)."""
    key = _sortable(key)
    if key.dtype == jnp.bool_:
        return key.astype(jnp.uint32)
    if jnp.issubdtype(key.dtype, jnp.unsignedinteger):
        return key.astype(jnp.uint64 if key.dtype.itemsize == 8 else jnp.uint32)
    if key.dtype.itemsize == 8:
        return lax.bitcast_convert_type(key, jnp.uint64) ^ jnp.uint64(1 << 63)
    key = key.astype(jnp.int32)
    return lax.bitcast_convert_type(key, jnp.uint32) ^ jnp.uint32(1 << 31)


def _key_bits(keys, bits):
    """Each key as unsigned words with the key's order, and the width of its bit field."""
    if bits is None:
        bits = (None,) * len(keys)
    if len(bits) != len(keys):
        raise ValueError(f"bits must give one width per key ({len(keys)}), got {bits!r}")
    fields = []
    for key, width in zip(keys, bits):
        words = _unsigned(key)
        full = 8 * words.dtype.itemsize
        if width is None:
            width = 1 if key.dtype == jnp.bool_ else full
        elif not (jnp.issubdtype(key.dtype, jnp.integer) or key.dtype == jnp.bool_):
            raise ValueError(f"bits: a width is only for integer keys, got dtype {key.dtype}")
        elif not 1 <= width <= full:
            raise ValueError(f"bits: widths lie in [1, {full}] for dtype {key.dtype}, got {width}")
        # An integer key declared to lie in [0, 2**width) keeps its low `width` bits (the
        # sign flip of `_unsigned` only touches the top bit, which is then always the same).
        fields.append((words, width))
    return fields


def _digit(fields, low: int, high: int) -> jax.Array:
    """Bits [low, high) of the keys laid end to end (the first key least significant), uint32."""
    digit = None
    offset = 0
    for words, width in fields:
        start, stop = max(low, offset), min(high, offset + width)
        if start < stop:
            part = words >> jnp.asarray(start - offset, words.dtype)  # bits [start, stop)
            part = part & jnp.asarray((1 << (stop - start)) - 1, words.dtype)
            part = part.astype(jnp.uint32) << jnp.uint32(start - low)
            digit = part if digit is None else digit | part
        offset += width
    return digit


def _radix_lexsort(keys, axis: int, bits) -> jax.Array:
    """`lexsort` for at most RADIX_MAX items along `axis`: digit passes (see above)."""
    fields = _key_bits([jnp.moveaxis(k, axis, -1) for k in keys], bits)
    shape = fields[0][0].shape
    n = shape[-1]
    # Each pass sorts (digit << position_bits | position) words: as wide a digit as the
    # positions leave room for.
    position_bits = max(1, (n - 1).bit_length())
    digit_bits = 32 - position_bits
    total = sum(width for _, width in fields)
    position = lax.broadcasted_iota(jnp.uint32, shape, len(shape) - 1)
    mask = jnp.uint32((1 << position_bits) - 1)
    order = None
    for low in range(0, total, digit_bits):  # least significant digit first
        digit = _digit(fields, low, min(total, low + digit_bits))
        if order is not None:
            digit = jnp.take_along_axis(digit, order, axis=-1, mode="promise_in_bounds")
        word = (digit << jnp.uint32(position_bits)) | position
        moved = (lax.sort(word, dimension=len(shape) - 1) & mask).astype(jnp.int32)
        order = moved if order is None else jnp.take_along_axis(
            order, moved, axis=-1, mode="promise_in_bounds")
    return jnp.moveaxis(order, -1, axis)


def lexsort(keys, axis: int = -1, *, bits=None) -> jax.Array:
    """`jnp.lexsort(keys, axis)`, exactly (the last key is the primary one, stable), faster.

    Args:
        keys: sequence of arrays of one shape; floats, integers and bools may be mixed.
        axis: the axis to sort along.
        bits: optional widths, one per key (None: the dtype's): an integer key given a width
            w must hold integers in [0, 2**w) (e.g. front indices, w = N.bit_length()), and
            then takes only w bits of the radix passes' digits. Values outside that range
            give a wrong order; nothing checks them.

    Returns:
        int32 indices, the shape of the keys.
    """
    keys = [jnp.asarray(k) for k in keys]
    axis = axis % keys[0].ndim
    if keys[0].shape[axis] <= RADIX_MAX:
        return _radix_lexsort(keys, axis, bits)
    _key_bits(keys, bits)  # the same checks
    index = lax.broadcasted_iota(jnp.int32, keys[0].shape, axis)
    operands = [_sortable(k) for k in reversed(keys)] + [index]
    return lax.sort(operands, dimension=axis, num_keys=len(keys), is_stable=True)[-1]


def argsort_bits(keys: jax.Array) -> jax.Array:
    """Stable argsort of uint32 keys along the last axis, (..., N) -> (..., N) int32.

    For N <= PACKED_MAX the key's top 32 - ceil(log2 N) bits and the index share one uint32:
    the order is that of the truncated keys, ties (~N**2 / 2**23 likely per draw at N = 200,
    instead of ~N**2 / 2**33) kept in index order. For random keys both give a uniformly
    random permutation up to those ties; for hashes, a collision is only more likely. Above
    PACKED_MAX, the exact stable argsort (`lexsort`, two passes).
    """
    n = keys.shape[-1]
    if n > PACKED_MAX:
        return lexsort((keys,))
    index = lax.broadcasted_iota(jnp.uint32, keys.shape, keys.ndim - 1)
    shift = max(1, (n - 1).bit_length())
    packed = ((keys >> shift) << shift) | index
    order = lax.sort(packed, dimension=keys.ndim - 1) & jnp.uint32((1 << shift) - 1)
    return order.astype(jnp.int32)


class PairOrder(NamedTuple):
    """Rows of a two-objective set sorted by (f1, f2), and their runs of equal rows.

    Attributes:
        order: (N,) int32, `lexsort((f[:, 1], f[:, 0]))`.
        group_start: (N,) int32, for each sorted position, the position where its run of equal
            rows starts (equal in `jnp.sort`'s total order: -0.0 equals 0.0, NaN equals NaN).
        row_group: (N,) int32, each row's `group_start`, in row order.
    """

    order: jax.Array
    group_start: jax.Array
    row_group: jax.Array


def pair_order(f: jax.Array) -> PairOrder:
    """The (f1, f2) order of an (N, 2) set, which NSGA-II's sorting and indicators share."""
    n = f.shape[0]
    order = lexsort((f[:, 1], f[:, 0]))
    keys = _sortable(f)[order]
    new_group = jnp.concatenate([jnp.ones(1, bool), any_columns(keys[1:] != keys[:-1])])
    positions = jnp.arange(n, dtype=jnp.int32)
    group_start = lax.cummax(jnp.where(new_group, positions, 0))
    row_group = jnp.zeros(n, jnp.int32).at[order].set(group_start)
    return PairOrder(order, group_start, row_group)


def subset_order(pair: PairOrder, rows: jax.Array) -> jax.Array:
    """`lexsort((f[rows, 1], f[rows, 0]))` of the rows `rows` (K,) of the set that `pair`
    sorts: one radix pass of (run, position) for up to 32,768 rows, not a sort of two floats."""
    n = pair.order.shape[0]
    return lexsort((pair.row_group[rows],), bits=(max(1, (n - 1).bit_length()),))
