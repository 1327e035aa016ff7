"""Compiled programs kept on disk, so that a warm process neither traces nor lowers them.

JAX's persistent cache (:mod:`qcm_jax.compilation_cache`) stores XLA's executables keyed by
the lowered program, so a fresh process still traces every jit function and lowers it to
StableHLO before it can look one up: ~0.3 s of a warm 100,000-design sweep (2 s), ~1.5 s of a
warm ``reproduce`` (5 s) on the 2-core test machine. A :class:`Program` keys an executable by
what fixes the program without tracing it:

* the function (its module and name) and the source code of this package (every ``.py`` and
  ``.cc`` file, hashed once per process): an edit anywhere makes every entry stale;
* its static arguments (numbers, strings, dtypes, tuples, NamedTuples and dataclasses of them;
  an object may give its own
  ``cache_key``; anything else is simply not cached on disk) and the tree structure, shapes,
  dtypes and weak types of the others;
* jax, jaxlib, numpy and evosax versions, the backend and its devices, JAX's tracing
  configuration (x64 and the other flags its own jit cache is keyed by), every ``JAX_*`` and
  ``QCM_JAX_*`` environment variable and ``XLA_FLAGS``, and the native kernel's thread count
  (a compile-time attribute of its custom call).

Entries are ``jax.experimental.serialize_executable`` payloads (a pickle: loaded only from a
folder of this user's that nobody else may write, as the native kernel's libraries are), in
``programs/`` beside JAX's cache, written atomically, at most :data:`MAX_ENTRIES` (oldest
removed first). A native kernel library a program calls is recorded with it and loaded
before the program runs. Any failure (a corrupt or incompatible entry, a full disk) falls
back to tracing and compiling as JAX would; with the cache off (``QCM_JAX_CACHE_DIR=off``,
``QCM_JAX_PROGRAMS=off``, or a script that never calls
:func:`qcm_jax.compilation_cache.enable`), and in a process with several devices, a
:class:`Program` is ``jax.jit``. Called under a transformation (its arguments tracers), it
is ``jax.jit`` too.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import importlib.metadata
import os
import pickle
import re
import threading
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np
from jax._src import config as jax_config  # its thread-local context managers

__all__ = ["Program", "MAX_ENTRIES", "ENV_PROGRAMS", "enable"]

MAX_ENTRIES = 256
ENV_PROGRAMS = "QCM_JAX_PROGRAMS"  # "off": programs are traced in every process (JAX's cache only)
_FOLDER: list[Path | None] = [None]
_RECORD = threading.local()  # the native libraries a program being compiled calls


def enable(folder: Path | None) -> None:
    """Keep programs in ``folder`` (None: not on disk). Called by
    :func:`qcm_jax.compilation_cache.enable` with its folder's ``programs/``."""
    _FOLDER[0] = folder


def note_native(key: tuple) -> None:
    """Record that the program being compiled on this thread calls the native library
    ``key`` (:func:`qcm_jax.native.recurrence` calls this while it is traced)."""
    notes = getattr(_RECORD, "notes", None)
    if notes is not None and key not in notes:
        notes.append(key)


class _NotStable(Exception):
    """An argument whose value cannot be written into a key that is the same in every
    process."""


def _stable(x) -> str:
    """A text that says ``x`` the same way in every process, or :class:`_NotStable`."""
    key = getattr(x, "cache_key", None)
    if isinstance(key, str):
        return f"<{key}>"
    if x is None or isinstance(x, (bool, int, float, str, np.dtype, np.generic)):
        return repr(x)
    if isinstance(x, type) and issubclass(x, np.generic):
        return repr(np.dtype(x))
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        fields = ", ".join(f"{f.name}={_stable(getattr(x, f.name))}"
                           for f in dataclasses.fields(x))
        return f"{type(x).__qualname__}({fields})"
    if isinstance(x, tuple):  # NamedTuples included: their class name and fields
        return f"{type(x).__qualname__}({', '.join(_stable(v) for v in x)})"
    if isinstance(x, (list, dict)):
        items = x.items() if isinstance(x, dict) else enumerate(x)
        return f"{type(x).__name__}[{', '.join(f'{k!r}: {_stable(v)}' for k, v in items)}]"
    raise _NotStable(type(x).__name__)


def _aval(x) -> str:
    if isinstance(x, jax.core.Tracer):
        raise _NotStable("a tracer")
    if isinstance(x, jax.Array) and len(x.sharding.device_set) != 1:
        raise _NotStable("an array on several devices")
    if isinstance(x, (bool, int, float, complex)):
        return f"weak {type(x).__name__}"
    if not hasattr(x, "shape") or not hasattr(x, "dtype"):
        raise _NotStable(type(x).__name__)
    try:
        dtype = np.dtype(x.dtype).str
    except TypeError:  # a typed PRNG key, an extended dtype
        raise _NotStable(str(x.dtype)) from None
    weak = getattr(x, "weak_type", False)
    return f"{dtype}{tuple(x.shape)}{' weak' if weak else ''}"


_ENVIRONMENT: list[str] = []


def _environment() -> str:
    """Everything outside a call that shapes its program (see the module docstring)."""
    if not _ENVIRONMENT:
        import jaxlib

        from qcm_jax import native

        package = Path(__file__).parent
        digest = hashlib.sha256()
        for path in sorted(package.rglob("*")):
            if path.suffix in (".py", ".cc", ".h") and "__pycache__" not in path.parts:
                digest.update(str(path.relative_to(package)).encode())
                digest.update(path.read_bytes())
        try:  # the installed version, without importing evosax (~0.4 s)
            evosax_version = importlib.metadata.version("evosax")
        except importlib.metadata.PackageNotFoundError:  # pragma: no cover - a dependency
            evosax_version = "none"
        devices = jax.devices()
        env = sorted((k, v) for k, v in os.environ.items()
                     if k.startswith(("JAX_", "QCM_JAX_")) or k == "XLA_FLAGS")
        _ENVIRONMENT.append(repr((
            digest.hexdigest(), jax.__version__, jaxlib.__version__, np.__version__,
            evosax_version, jax.default_backend(), [d.device_kind for d in devices], env,
            native.threads())))
    return _ENVIRONMENT[0]


def _trace_context() -> str:
    """JAX's configuration that its own jit cache is keyed by (x64 and the rest), read at each
    call as jit does; object reprs without their addresses (an empty AxisEnv is the same
    everywhere)."""
    try:
        return re.sub(r" at 0x[0-9a-fA-F]+", "", repr(jax_config.trace_context()))
    except Exception:  # pragma: no cover - a private API: fall back to the main flag
        return repr(jax.config.jax_enable_x64)


class Program:
    """``jax.jit(fun, static_argnames=...)`` whose compiled executables a later process
    loads from disk instead of tracing, lowering and compiling ``fun`` again.

    Called as the jit would be; static arguments by keyword. Results are those of the jit,
    bit for bit (it is the same executable).
    """

    def __init__(self, fun, *, static_argnames=(), **jit_options):
        self._jit = jax.jit(fun, static_argnames=static_argnames, **jit_options)

        # The same function under another name, for the compilations that are kept: XLA:CPU
        # serializes only an executable it compiled itself (one read back from JAX's cache
        # serializes without its kernels: "Function ... not found" when it runs), and the
        # module's name is part of JAX's cache key, so this one is never found there.
        def kept(*args, **kwargs):
            return fun(*args, **kwargs)

        kept.__name__ = kept.__qualname__ = f"{getattr(fun, '__name__', 'program')}_kept"
        self._fresh = jax.jit(kept, static_argnames=static_argnames, **jit_options)
        self._static = tuple(static_argnames)
        self._name = f"{fun.__module__}.{fun.__qualname__}"
        self._memory: dict = {}
        self._lock = threading.Lock()
        self.__wrapped__ = fun
        self.__doc__ = fun.__doc__

    def lower(self, *args, **kwargs):
        return self._jit.lower(*args, **kwargs)

    def _cache_size(self) -> int:
        """Programs this process holds (as ``jax.jit``'s): a repeat call adds none."""
        return self._jit._cache_size() + len(self._memory)

    def __call__(self, *args, **kwargs):
        folder = _FOLDER[0]
        statics = {k: kwargs[k] for k in self._static if k in kwargs}
        if folder is None or len(statics) != len(kwargs) or not _one_device():
            return self._jit(*args, **kwargs)
        try:
            leaves, tree = jax.tree_util.tree_flatten(args)
            signature = repr((str(tree), [_aval(x) for x in leaves],
                              sorted((k, _stable(v)) for k, v in statics.items()),
                              _trace_context()))
        except _NotStable:
            return self._jit(*args, **kwargs)
        with self._lock:
            executable = self._memory.get(signature)
        if executable is None:
            executable = self._load_or_compile(folder, signature, args, statics)
            with self._lock:
                self._memory[signature] = executable
        if not isinstance(executable, _Loaded):
            return executable(*args)
        try:
            return executable.compiled(*args)
        except jax.errors.JaxRuntimeError as err:  # an entry that does not run here: forgotten
            if "not found" not in str(err).lower():
                raise  # the program's own error, not the entry's
            executable.path.unlink(missing_ok=True)
            with self._lock:
                self._memory[signature] = self._jit.lower(*args, **statics).compile()
            return self._memory[signature](*args)

    def _load_or_compile(self, folder: Path, signature: str, args, statics):
        digest = hashlib.sha256(repr((self._name, signature, _environment())).encode())
        path = folder / f"{self._name.rsplit('.', 1)[-1]}-{digest.hexdigest()[:40]}.exe"
        loaded = _load(path)
        if loaded is not None:
            return _Loaded(loaded, path)
        if not _writable(folder):
            return self._jit.lower(*args, **statics).compile()
        try:
            no_cache_writes = jax_config.persistent_cache_min_compile_time_secs(float("inf"))
        except Exception:  # pragma: no cover - a JAX without this context: not kept
            return self._jit.lower(*args, **statics).compile()
        _RECORD.notes = []
        try:
            # compiled afresh, and not written to JAX's cache (this thread only)
            with no_cache_writes:
                compiled = self._fresh.lower(*args, **statics).compile()
            natives = list(_RECORD.notes)
        finally:
            _RECORD.notes = None
        _save(path, compiled, natives)
        return compiled


@functools.lru_cache(maxsize=1)
def _one_device() -> bool:
    """Programs are kept for one device in one process only (an executable is loaded for the
    devices it was compiled for; with several, which ones is the caller's to say)."""
    return jax.process_count() == 1 and jax.device_count() == 1


class _Loaded(NamedTuple):
    compiled: object  # jax.stages.Compiled
    path: Path


def _trusted(folder: Path) -> bool:
    from qcm_jax.native import _is_private

    try:
        return _is_private(folder)
    except OSError:
        return False


def _load(path: Path):
    """The executable kept at ``path``, or None (none there, or it cannot be used)."""
    from jax.experimental import serialize_executable

    from qcm_jax import native

    try:
        if not path.is_file() or not _trusted(path.parent):
            return None
        payload, in_tree, out_tree, natives = pickle.loads(path.read_bytes())
        for key in natives:
            native._library(*key)
        executable = serialize_executable.deserialize_and_load(payload, in_tree, out_tree)
        os.utime(path)  # recently used: the last to be removed
        return executable
    except Exception:  # corrupt, from another jaxlib, a library that no longer builds
        return None


def _writable(folder: Path) -> bool:
    try:
        folder.mkdir(mode=0o700, parents=True, exist_ok=True)
        return _trusted(folder) and os.access(folder, os.W_OK)
    except OSError:
        return False


def _save(path: Path, compiled, natives) -> None:
    from jax.experimental import serialize_executable

    from qcm_jax.files import atomic_write_bytes

    folder = path.parent
    try:
        payload, in_tree, out_tree = serialize_executable.serialize(compiled)
        atomic_write_bytes(path, pickle.dumps((payload, in_tree, out_tree, natives)))
        entries = sorted(folder.glob("*.exe"), key=lambda p: p.stat().st_mtime)
        for old in entries[: max(0, len(entries) - MAX_ENTRIES)]:
            old.unlink(missing_ok=True)
    except Exception:  # a program that cannot be kept is compiled again next time
        return
