"""Test configuration: 64-bit JAX is on for the whole suite (as diffrax/equinox do).

Library code never relies on the default dtype: every simulation names its dtype, so float32
runs stay float32 here and float64 references are available to every test. What x64 does
change (NSGA-II's random stream, the dtype of what is left to JAX's default) is what CLI users
do not run: the ``x64`` fixture runs a test in both settings (tests/test_float32_path.py).
"""

import os
import tempfile

os.environ.setdefault("XLA_FLAGS", "")
# The suite's own compilation cache (shared by its in-process and subprocess CLI runs), not
# the user's ~/.cache/qcm_jax/xla.
os.environ.setdefault("QCM_JAX_CACHE_DIR", tempfile.mkdtemp(prefix="qcm-jax-test-xla-"))
import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)


import pytest  # noqa: E402
from hypothesis import settings as _hypothesis_settings  # noqa: E402

# CI draws the same hypothesis examples every run (a red CI is then never a fluke of one
# run's random draws); a developer's runs stay random, to find new failing inputs.
_hypothesis_settings.register_profile("ci", derandomize=True)
if os.environ.get("CI"):
    _hypothesis_settings.load_profile("ci")


@pytest.fixture(params=[False, True], ids=["x64-off", "x64-on"])
def x64(request):
    """Run a test both as CLI users run (x64 off: float32 by default, and NSGA-II's random
    stream in float32) and as the rest of the suite does (x64 on); yields the setting."""
    before = bool(jax.config.jax_enable_x64)
    jax.config.update("jax_enable_x64", request.param)
    try:
        yield request.param
    finally:
        jax.config.update("jax_enable_x64", before)


@pytest.fixture
def x64_off():
    """x64 off for one test, as CLI users run; JAX's in-process caches are keyed on it, so
    tests that run the same CLI command this way compile its programs once between them."""
    before = bool(jax.config.jax_enable_x64)
    jax.config.update("jax_enable_x64", False)
    try:
        yield
    finally:
        jax.config.update("jax_enable_x64", before)
