"""The CLI's persistent compilation cache really stores programs (a size-bounded JAX cache is
disabled, with only a warning, when its file locking is missing)."""

import os
import subprocess
import sys


def test_cli_fills_the_persistent_cache(tmp_path):
    cache = tmp_path / "xla"
    env = {**os.environ, "QCM_JAX_CACHE_DIR": str(cache)}
    run = subprocess.run([sys.executable, "-m", "qcm_jax", "simulate", "--fn", "1", "--xi", "0.2",
                          "--length", "20", "--out", str(tmp_path / "o"), "--quiet"],
                         env=env, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert "filelock" not in run.stderr
    assert cache.is_dir() and len(list(cache.iterdir())) >= 3
