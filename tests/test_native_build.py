"""How the native kernel is built: the compiler command, the cache key, the cache folder, the
pinned floating-point contraction and a compiler that hangs.

Fake compilers (small shell scripts on a private PATH) stand in for the real one: they log how
they were called and write a placeholder "library", which is all ``native._build`` needs (it
returns the path; loading is ``_library``'s part, tested in test_native.py).
"""

from __future__ import annotations

import os
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

from qcm_jax import native

DEFINES = ("-DQCM_N=4", "-DQCM_M=3", "-DQCM_CMASK=0x51fULL", "-DQCM_ROADS=2")

FAKE = """#!/bin/sh
# a fake C++ compiler: logs its arguments, answers --version, writes the -o file
echo "$@" >> "{log}"
if [ "$1" = "--version" ]; then echo "fake c++ ${{FAKE_CXX_VERSION:-1.0}}"; exit 0; fi
{body}
while [ $# -gt 0 ]; do
  if [ "$1" = "-o" ]; then echo built > "$2"; fi
  shift
done
"""


def _fake(folder: Path, name: str, body: str = "") -> tuple[Path, Path]:
    folder.mkdir(parents=True, exist_ok=True)
    log = folder / f"{name}.log"
    path = folder / name
    path.write_text(FAKE.format(log=log, body=body))
    path.chmod(0o755)
    return path, log


@pytest.fixture
def fake_env(tmp_path, monkeypatch):
    """A private PATH holding the fake compilers, a fresh cache folder, a clean version memo."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    monkeypatch.setenv("PATH", f"{bin_dir}{os.pathsep}{os.environ['PATH']}")
    monkeypatch.setenv(native.ENV_DIR, str(tmp_path / "cache"))
    native._compiler_version.cache_clear()
    yield bin_dir
    native._compiler_version.cache_clear()


def _calls(log: Path) -> list[list[str]]:
    return [line.split() for line in log.read_text().splitlines()] if log.exists() else []


def test_cxx_with_arguments_is_one_command(fake_env, monkeypatch):
    wrapper, log = _fake(fake_env, "fakecache")
    monkeypatch.setenv("CXX", "fakecache --as g++")  # as in CXX="ccache g++"
    assert native._compiler() == (str(wrapper), "--as", "g++")
    target = native._build(DEFINES)
    assert target.read_text() == "built\n"
    build = [c for c in _calls(log) if "-o" in c]
    assert build and build[0][:2] == ["--as", "g++"], build


def test_an_unknown_cxx_falls_back_to_the_usual_names(fake_env, monkeypatch):
    monkeypatch.setenv("CXX", "no-such-compiler-here --flag")
    cxx = native._compiler()
    assert Path(cxx[0]).name in ("c++", "g++", "clang++") and len(cxx) == 1


def test_floating_point_contraction_is_pinned(fake_env, monkeypatch):
    """The lax.scan kernel's arithmetic is contracted into FMAs by XLA:CPU; so must the native
    kernel's be, whatever the compiler's default (bit-identity: tests/test_native.py)."""
    fake, log = _fake(fake_env, "fakecxx")
    monkeypatch.setenv("CXX", str(fake))
    native._build(DEFINES)
    build = [c for c in _calls(log) if "-o" in c]
    assert build and all("-ffp-contract=fast" in c for c in build)
    assert sum(f.startswith("-ffp-contract") for f in native._FLAGS) == 1


def test_the_compiler_version_is_part_of_the_cache_key(fake_env, monkeypatch):
    fake, log = _fake(fake_env, "fakecxx")
    monkeypatch.setenv("CXX", str(fake))
    monkeypatch.setenv("FAKE_CXX_VERSION", "11.1")
    old = native._build(DEFINES)
    n_builds = sum("-o" in c for c in _calls(log))
    assert native._build(DEFINES) == old  # the same compiler: cached, not built again
    assert sum("-o" in c for c in _calls(log)) == n_builds
    native._compiler_version.cache_clear()  # a new process after the compiler's upgrade
    monkeypatch.setenv("FAKE_CXX_VERSION", "12.2")
    new = native._build(DEFINES)
    assert new != old and new.exists() and old.exists()
    assert sum("-o" in c for c in _calls(log)) == n_builds + 1


@pytest.mark.parametrize("hangs_at, message", [
    # The fake's child (sleep) holds the pipes, as a real driver's cc1plus would.
    pytest.param('[ "$1" != "--version" ] && sleep 60', "no result after 1 s", id="build"),
    pytest.param("sleep 60", "did not answer", id="version"),
])
def test_a_hanging_compiler_is_given_up_quickly(fake_env, monkeypatch, hangs_at, message):
    fake, log = _fake(fake_env, "hungcxx", body="")
    fake.write_text(f"#!/bin/sh\necho \"$@\" >> {log}\n{hangs_at}\n")
    monkeypatch.setenv("CXX", str(fake))
    monkeypatch.setattr(native, "BUILD_TIMEOUT_S", 1.0)
    start = time.monotonic()
    with pytest.raises(native.NativeError, match=message):
        native._build(DEFINES)
    assert time.monotonic() - start < 10.0
    assert sum("-o" in c for c in _calls(log)) <= 1  # a hung build is not tried a second time
    cache = Path(os.environ[native.ENV_DIR])
    assert not cache.exists() or not list(cache.iterdir())  # no partial library left


@pytest.fixture
def no_home_cache(tmp_path, monkeypatch):
    """``$QCM_JAX_NATIVE_DIR`` unusable (under a regular file: fails for root too) and a
    private temporary folder."""
    (tmp_path / "plain").write_text("not a folder")
    monkeypatch.setenv(native.ENV_DIR, str(tmp_path / "plain" / "native"))
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    monkeypatch.setattr(native.tempfile, "tempdir", str(tmp))
    return tmp


def test_an_unwritable_cache_falls_back_to_one_private_folder(no_home_cache):
    first = native._cache_dir()
    assert first.parent == no_home_cache and first.name == f"qcm_jax-native-{os.getuid()}"
    assert native._cache_dir() == first  # the next call (process) finds the same library
    info = first.lstat()
    assert stat.S_IMODE(info.st_mode) & 0o077 == 0 and info.st_uid == os.getuid()
    assert list(no_home_cache.iterdir()) == [first]


def test_a_shared_fallback_folder_is_never_used_and_no_folder_is_left(no_home_cache):
    shared = no_home_cache / f"qcm_jax-native-{os.getuid()}"
    shared.mkdir()
    shared.chmod(0o777)  # anyone could have put a library there
    code = (
        "import sys, tempfile\n"
        "from qcm_jax import native\n"
        f"tempfile.tempdir = {str(no_home_cache)!r}\n"
        "print(native._cache_dir())\n"
    )
    env = dict(os.environ)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=env, timeout=120, check=True)
    used = Path(proc.stdout.strip())
    assert used != shared and used.parent == no_home_cache
    assert not used.exists(), "the process left its temporary folder behind"
    assert sorted(no_home_cache.iterdir()) == [shared]
