"""Packaging states what the code needs: the jax lower bound (and that the installed jax meets
it and has what the code calls), the licence and its setuptools floor, and the persistent XLA
cache's size bound."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import jax
import pytest

from qcm_jax.cli import _args

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())


def _version(text: str) -> tuple[int, ...]:
    return tuple(int(part) for part in re.findall(r"\d+", text)[:3])


def _lower_bound(name: str) -> tuple[int, ...]:
    for dep in PYPROJECT["project"]["dependencies"]:
        match = re.fullmatch(rf"{name}\s*>=\s*([0-9.]+)", dep)
        if match:
            return _version(match.group(1))
    raise AssertionError(f"no {name}>=... in pyproject's dependencies")


def test_jax_lower_bound_is_what_the_code_uses():
    # 0.7 has the top-level jax.shard_map (older releases: jax.experimental.shard_map only).
    assert _lower_bound("jax") >= (0, 7, 0)
    assert _version(jax.__version__) >= _lower_bound("jax")


def test_the_jax_api_the_code_calls_exists():
    assert callable(jax.shard_map)
    for name in ("ffi_call", "include_dir", "register_ffi_target", "pycapsule"):
        assert callable(getattr(jax.ffi, name)), name
    used = "".join(p.read_text() for p in (ROOT / "qcm_jax").rglob("*.py"))
    assert "jax.shard_map" in used and "jax.ffi." in used  # what this test guards is used


def test_licence_string_has_its_file_and_setuptools_floor():
    project = PYPROJECT["project"]
    assert project["license"] == "MIT" and "LICENSE" in project["license-files"]
    assert (ROOT / "LICENSE").read_text().startswith("MIT License")
    floor = [r for r in PYPROJECT["build-system"]["requires"] if r.startswith("setuptools")]
    assert floor and _version(floor[0]) >= (77,)  # the first to accept license = "SPDX"


@pytest.fixture
def jax_cache_config():
    names = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs",
             "jax_persistent_cache_min_entry_size_bytes", "jax_compilation_cache_max_size")
    before = {name: getattr(jax.config, name) for name in names}
    yield
    for name, value in before.items():
        jax.config.update(name, value)


def test_the_persistent_cache_is_bounded(jax_cache_config, monkeypatch, tmp_path):
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    monkeypatch.setenv("QCM_JAX_CACHE_DIR", str(tmp_path / "xla"))
    monkeypatch.delenv("QCM_JAX_CACHE_MAX_MB", raising=False)
    _args._compilation_cache()
    assert jax.config.jax_compilation_cache_max_size == _args.CACHE_MAX_MB * 2**20 > 0
    monkeypatch.setenv("QCM_JAX_CACHE_MAX_MB", "5")
    _args._compilation_cache()
    assert jax.config.jax_compilation_cache_max_size == 5 * 2**20
    for bad in ("0", "-1", "big", "nan"):
        monkeypatch.setenv("QCM_JAX_CACHE_MAX_MB", bad)
        with pytest.raises(_args.UsageError, match="QCM_JAX_CACHE_MAX_MB"):
            _args._compilation_cache()
