"""Run metadata: what meta.json records so that a run can be reproduced.

The project's version and git state, the versions of the libraries, the JAX backend and
devices, the machine, the settings, the seeds and the command line. This module knows nothing
physical, and nothing of the kernels: which one ran is the caller's to say (``kernel=``), so
writing a spectral run's meta.json never imports :mod:`qcm_jax.native` (which may build the
C++ kernel on first use).
"""

from __future__ import annotations

import datetime as _dt
import os
import platform
import subprocess
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from qcm_jax.serialize import to_jsonable

__all__ = ["KERNEL_NAMES", "git_state", "project_version", "run_meta"]

# What ``run_meta(kernel=...)`` may record: the time-domain kernels of qcm_jax.native
# (bit-identical numbers) and the frequency-domain method.
KERNEL_NAMES = ("native", "scan", "spectral")


def _dist_version(name: str) -> str | None:
    from importlib import metadata

    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def project_version() -> str:
    """The installed qcm-jax version (the package's ``__version__`` in a bare checkout)."""
    version = _dist_version("qcm-jax")
    if version:
        return version
    try:
        import qcm_jax

        return str(getattr(qcm_jax, "__version__", "unknown"))
    except ImportError:
        return "unknown"


def _git(args: list[str], cwd: Path) -> str | None:
    try:
        done = subprocess.run(
            ["git", *args],
            cwd=cwd,
            capture_output=True,
            text=True,
            timeout=5,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip() if done.returncode == 0 else None


def git_state() -> dict[str, Any]:
    """``{"commit", "dirty"}`` of the git checkout holding this source, ``None`` each where it
    is not one (an installed copy) or git cannot tell."""
    source_root = Path(__file__).resolve().parent.parent
    top = _git(["rev-parse", "--show-toplevel"], source_root)
    # An installed copy in site-packages may sit inside some unrelated repository; only report
    # a commit when the repository is the one holding this source tree.
    if top is None or Path(top).resolve() != source_root:
        return {"commit": None, "dirty": None}
    commit = _git(["rev-parse", "HEAD"], source_root)
    # --no-optional-locks: reading the status must not rewrite the index of the user's checkout.
    status = _git(["--no-optional-locks", "status", "--porcelain"], source_root)
    return {"commit": commit, "dirty": None if status is None else bool(status)}


def _jax_state(kernel: str | None) -> dict[str, Any]:
    try:
        import jax

        state = {
            "backend": jax.default_backend(),
            "devices": [str(d) for d in jax.devices()],
            "x64": bool(jax.config.read("jax_enable_x64")),
        }
    except Exception as exc:  # noqa: BLE001 - a broken accelerator setup must not stop the run
        state = {
            "backend": None,
            "devices": [],
            "x64": None,
            "error": f"{type(exc).__name__}: {exc}",
        }
    return {**state, "kernel": kernel}


def run_meta(
    settings: Mapping[str, Any],
    *,
    kernel: str | None = None,
    seeds: Any = None,
    command: list[str] | str | None = None,
) -> dict[str, Any]:
    """Everything needed to reproduce a run, as a JSON-serializable dict.

    Args:
        settings: the full effective settings (for example the merged scenario).
        kernel: what computed the run's numbers, one of :data:`KERNEL_NAMES` (the time-domain
            ``"native"`` or ``"scan"``, or ``"spectral"``), as the caller ran it
            (:func:`qcm_jax.simulate.kernel_name`); ``None``: not recorded.
        seeds: the seeds used (any JSON-able value, arrays included).
        command: the command line; defaults to ``sys.argv``.

    Returns:
        a dict with keys ``qcm_jax_version``, ``git`` (``commit``, ``dirty``; ``None`` when the
        source is not a git checkout), ``versions`` (python, jax, jaxlib, numpy, evosax,
        matplotlib, scipy), ``jax`` (``backend``, ``devices``, ``x64``, ``kernel``), ``platform``,
        ``timestamp_utc`` (ISO 8601), ``settings``, ``seeds`` and ``command``.

    Raises:
        ValueError: ``kernel`` is not one of :data:`KERNEL_NAMES` or ``None``.
    """
    if kernel is not None and kernel not in KERNEL_NAMES:
        raise ValueError(f"kernel = {kernel!r}: expected one of {', '.join(KERNEL_NAMES)} or None")
    versions = {"python": platform.python_version()}
    for dist in ("jax", "jaxlib", "numpy", "evosax", "matplotlib", "scipy"):
        versions[dist] = _dist_version(dist)
    meta = {
        "qcm_jax_version": project_version(),
        "git": git_state(),
        "versions": versions,
        "jax": _jax_state(kernel),
        "platform": {
            "system": platform.platform(),
            "machine": platform.machine(),
            "processor": platform.processor() or None,
            "cpu_count": os.cpu_count(),
            "python_implementation": platform.python_implementation(),
        },
        "timestamp_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "settings": settings,
        "seeds": seeds,
        "command": list(sys.argv) if command is None else command,
    }
    return to_jsonable(meta)
