"""Files and folders: atomic writes, output folders, figures.

This module knows nothing physical. Every writer of qcm_jax goes through :func:`atomic_write`:
the bytes land in a temporary file in the destination folder, are flushed and fsynced, and only
then ``os.replace`` puts the file under its final name. A crash or an exception therefore leaves
either the old file or the new one, never half of one, and no temporary file behind.

The formats written this way live beside it: :mod:`qcm_jax.csv_writer` (CSV),
:mod:`qcm_jax.serialize` (JSON, NPZ), :mod:`qcm_jax.checkpoints` (checksummed NPZ) and
:mod:`qcm_jax.metadata` (what meta.json records).
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

from qcm_jax.errors import InputError

__all__ = [
    "OutputError",
    "OutputExistsError",
    "PathLike",
    "atomic_write",
    "atomic_write_bytes",
    "atomic_write_text",
    "check_out_dir",
    "prepare_out_dir",
    "safe_join",
    "save_figure",
]

PathLike = str | os.PathLike


class OutputError(InputError):
    """An output folder or file cannot be used (not creatable, not writable, not a folder):
    bad input (an :class:`~qcm_jax.errors.InputError`, so a ``ValueError``).

    ``str()`` names the parameter (``out = PATH: why``); :attr:`parameter`, :attr:`path` and
    :attr:`reason` let a front end say it in its own words (the CLI: ``--out PATH: why``).
    """

    def __init__(self, path, reason: str, *, parameter: str = "out"):
        self.path, self.reason, self.parameter = Path(path), reason, parameter
        super().__init__(f"{parameter} = {self.path}: {reason}{self._remedy()}")

    def _remedy(self) -> str:
        return ""


class OutputExistsError(OutputError):
    """The output folder exists and is not empty, and overwriting was not allowed."""

    def __init__(self, path):
        super().__init__(path, "folder exists and is not empty")

    def _remedy(self) -> str:
        return " (force=True overwrites it)"


# --------------------------------------------------------------------------------------------
# Atomic writes
# --------------------------------------------------------------------------------------------


def _default_file_mode() -> int:
    # mkstemp creates files 0600; final outputs should get the usual 0666 & ~umask. Reading the
    # umask with os.umask() would briefly change it for every thread, so read it from /proc.
    try:
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("Umask:"):
                    return 0o666 & ~int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    return 0o644


def _fsync_dir(folder: Path) -> None:
    # Makes the rename itself durable on POSIX; not possible (nor needed) on every platform.
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write(
    path: PathLike,
    writer: Callable[[IO[Any]], object],
    *,
    binary: bool = True,
    suffix: str | None = None,
    encoding: str = "utf-8",
) -> Path:
    """Call ``writer(file)`` on a temporary file next to ``path``, then rename it to ``path``.

    Args:
        path: final file name; its folder must exist.
        writer: writes the content into the open file object it is given.
        binary: open the temporary file in binary (``"wb"``) or text (``"w"``) mode.
        suffix: temporary file suffix; defaults to the suffix of ``path`` (some writers, such
            as matplotlib, look at it).
        encoding: text encoding when ``binary`` is False.

    Returns:
        ``Path(path)``.

    If ``writer`` (or the flush, fsync or rename) raises, the temporary file is removed and the
    exception propagates; nothing appears under ``path`` and an existing file there is untouched.
    """
    final = Path(path)
    folder = final.parent if str(final.parent) else Path(".")
    if not folder.is_dir():
        raise OutputError(final, f"cannot write, folder {folder} does not exist",
                          parameter="path")
    suffix = final.suffix if suffix is None else suffix
    fd, tmp_name = tempfile.mkstemp(dir=folder, prefix=f".{final.name}.", suffix=suffix + ".tmp")
    tmp = Path(tmp_name)
    try:
        mode = final.stat().st_mode & 0o7777 if final.exists() else _default_file_mode()
        if hasattr(os, "fchmod"):
            os.fchmod(fd, mode)
        if binary:
            handle = os.fdopen(fd, "wb")
        else:
            handle = os.fdopen(fd, "w", encoding=encoding, newline="")
        fd = -1  # owned by handle from here on
        with handle:
            writer(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, final)
    except BaseException:
        if fd >= 0:
            os.close(fd)
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(folder)
    return final


def atomic_write_bytes(path: PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_write`)."""
    return atomic_write(path, lambda f: f.write(data), binary=True)


def atomic_write_text(path: PathLike, text: str, *, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically; newlines are written as given (no translation)."""
    return atomic_write(path, lambda f: f.write(text), binary=False, encoding=encoding)


def save_figure(fig: Any, path: PathLike, dpi: int = 150, **savefig_kwargs: Any) -> Path:
    """Save a matplotlib figure atomically; the format comes from the extension of ``path``.

    A PNG without ``savefig_kwargs`` is drawn once (layout and rendering in one pass) and
    written by :func:`qcm_jax.plots._png.write_png`: the pixels ``fig.savefig`` would give, in
    less time; any other format, any keyword, or ``savefig.*`` settings that change a saved
    figure (a tight bounding box, transparency) go through ``fig.savefig``.

    Raises:
        ValueError: ``path`` has no extension, or matplotlib cannot write that format.
    """
    final = Path(path)
    fmt = final.suffix[1:].lower()
    supported = fig.canvas.get_supported_filetypes()
    if fmt not in supported:
        allowed = ", ".join(sorted(supported))
        raise ValueError(
            f"save_figure: {final}: unknown figure format {fmt!r}; use one of {allowed}"
        )
    if fmt == "png" and not savefig_kwargs:
        from qcm_jax.plots import _png

        if _png.savefig_settings_plain():
            return atomic_write(final, lambda f: _png.write_png(fig, f, dpi), binary=True)
    return atomic_write(
        final, lambda f: fig.savefig(f, format=fmt, dpi=dpi, **savefig_kwargs), binary=True
    )


# --------------------------------------------------------------------------------------------
# Output folders
# --------------------------------------------------------------------------------------------


def check_out_dir(path: PathLike, *, force: bool = False) -> Path:
    """Check that ``path`` can be used as an output folder, creating nothing.

    Passes when ``path`` is an empty writable folder, a non-empty writable folder and ``force``
    is True, or does not exist and its nearest existing ancestor is a writable folder. Use it to
    validate every argument before computing anything; :func:`prepare_out_dir` then creates it.

    Returns:
        ``Path(path)`` with ``~`` expanded.

    Raises:
        OutputExistsError: the folder exists, is not empty, and ``force`` is False.
        OutputError: the path, or an ancestor, is not a folder, or it is not writable.
    """
    out = Path(path).expanduser()
    if out.exists():
        if not out.is_dir():
            raise OutputError(out, "exists and is not a folder")
        if not os.access(out, os.W_OK | os.X_OK):
            raise OutputError(out, "folder is not writable")
        if not force and any(out.iterdir()):
            raise OutputExistsError(out)
        return out
    ancestor = out.absolute().parent
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise OutputError(out, f"cannot create it, {ancestor} is not a folder")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise OutputError(out, f"cannot create it, {ancestor} is not writable")
    return out


def prepare_out_dir(path: PathLike, *, force: bool = False) -> Path:
    """Create the output folder ``path`` (and its parents) after :func:`check_out_dir`'s checks.

    With ``force`` an existing non-empty folder is accepted as is: nothing is deleted, files
    written later replace those of the same name.

    Returns:
        ``Path(path)`` with ``~`` expanded.

    Raises:
        OutputExistsError: the folder exists, is not empty, and ``force`` is False.
        OutputError: it cannot be created or a probe file cannot be written into it.
    """
    out = check_out_dir(path, force=force)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(out, f"cannot create folder ({exc.strerror or exc})") from exc
    try:
        # os.access can be wrong (network file systems, read-only mounts, root); a real file
        # cannot.
        with tempfile.TemporaryFile(dir=out):
            pass
    except OSError as exc:
        raise OutputError(out, f"folder is not writable ({exc.strerror or exc})") from exc
    return out


def safe_join(out_dir: PathLike, name: PathLike) -> Path:
    """``out_dir / name``, refusing any ``name`` that would land outside ``out_dir``.

    Raises:
        ValueError: ``name`` is empty, absolute, contains ``..``, or resolves (through a
            symbolic link) to a place outside ``out_dir``.
    """
    rel = Path(name)
    if not str(name) or rel == Path("."):
        raise ValueError(f"file name {str(name)!r}: must not be empty")
    if rel.is_absolute() or rel.anchor:
        raise ValueError(f"file name {str(name)!r}: must be relative to the output folder")
    if ".." in rel.parts:
        raise ValueError(f"file name {str(name)!r}: must not contain '..'")
    base = Path(out_dir)
    joined = base / rel
    base_real = base.resolve()
    joined_real = joined.resolve()
    if joined_real != base_real and base_real not in joined_real.parents:
        raise ValueError(
            f"file name {str(name)!r}: resolves to {joined_real}, outside the output folder "
            f"{base_real}"
        )
    return joined
