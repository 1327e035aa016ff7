"""Test configuration: 64-bit JAX is on for the whole suite (as diffrax/equinox do).

Library code never relies on the default dtype: every simulation names its dtype, so float32
runs stay float32 here and float64 references are available to every test.
"""

import os

os.environ.setdefault("XLA_FLAGS", "")
import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
