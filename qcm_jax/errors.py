"""The one exception class that means "the user's input is wrong" (not a bug in qcm_jax).

The command line reports an :class:`InputError` as one line with exit status 2 and anything
else as an internal error (exit status 1). It subclasses ``ValueError``, so code that catches
``ValueError`` from the library keeps working.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

__all__ = ["InputError", "input_errors"]


class InputError(ValueError):
    """A value given at the boundary (a flag, a file, a setting, a folder) is unusable; the
    message is one line that names it."""


@contextlib.contextmanager
def input_errors() -> Iterator[None]:
    """Treat a ``ValueError`` raised inside the block as bad input (an :class:`InputError`).

    For the places where user-given values are checked by library validators that raise a
    plain ``ValueError`` (``validate_design``, ``validate_scenario``, ...); keep such a block
    to validation only, so that a ``ValueError`` from a bug in the computation is not taken
    for the user's mistake.
    """
    try:
        yield
    except InputError:
        raise
    except ValueError as err:
        raise InputError(str(err)) from err
