"""Devices and processes: JAX's own runtime, nothing home-made.

* Many local devices: a batch is split over a 1-D :class:`jax.sharding.Mesh` along its design
  axis (``shard_map``, no collectives); every device runs the same elementwise kernel on its
  share, so the numbers do not depend on the device count. On a GPU host each GPU is a device.
  On a CPU host, :func:`use_cpu_devices` (the CLI's ``--devices N``, or ``QCM_JAX_DEVICES=N``)
  splits the host into N XLA devices. Caveat, measured with jaxlib 0.10.2: two CPU devices of one
  process running long computations at the same time can deadlock inside XLA's CPU runtime
  (all threads idle), so the default is one device and, on CPU, the reliable way to use every
  core is one process per core (below), which is also bit-identical.
* Many processes or hosts: :func:`initialize` starts ``jax.distributed`` (coordinator address,
  process count and id, or the variables cluster schedulers already set, e.g. SLURM); the mesh
  then spans every process's devices, each process computes the shards on its own devices, and
  results are gathered with ``multihost_utils.process_allgather`` (gloo collectives on CPU).
  Only process 0 writes files.
"""

from __future__ import annotations

import os
import socket

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

__all__ = [
    "AXIS",
    "use_cpu_devices",
    "initialize",
    "batch_mesh",
    "is_writer",
    "to_global",
    "to_host",
    "backend_started",
    "check_coordinator",
]

AXIS = "batch"
ENV_DEVICES = "QCM_JAX_DEVICES"


def backend_started() -> bool:
    """True once JAX has created its backends (device counts can no longer change)."""
    from jax._src import xla_bridge

    return bool(getattr(xla_bridge, "_backends", None))


def use_cpu_devices(n: int) -> None:
    """Split the CPU into ``n`` XLA devices; must run before JAX's first computation.

    Raises:
        ValueError: ``n`` < 1, or JAX already started with a different device count.
    """
    n = int(n)
    if n < 1:
        raise ValueError(f"devices = {n}: must be ≥ 1")
    if backend_started():
        have = jax.local_device_count()
        if jax.default_backend() == "cpu" and have != n:
            raise ValueError(
                f"devices = {n}: JAX already started with {have} CPU device(s); set "
                f"{ENV_DEVICES}={n} or call use_cpu_devices() before the first computation"
            )
        return
    jax.config.update("jax_num_cpu_devices", n)


def check_coordinator(address: str) -> None:
    """Fail fast, with a clear message, when a coordinator ``HOST:PORT`` cannot be reached."""
    host, sep, port = address.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"coordinator = {address!r}: expected HOST:PORT")
    try:
        socket.getaddrinfo(host, int(port))
    except OSError:
        raise ValueError(f"coordinator = {address!r}: unknown host {host!r}") from None


def initialize(coordinator: str | None = None, num_processes: int | None = None,
               process_id: int | None = None, *, timeout_s: int = 60) -> None:
    """Start JAX's multi-controller runtime (``jax.distributed.initialize``).

    With no arguments JAX reads the cluster's own variables (SLURM, Open MPI, …). On CPU the
    gloo collectives are selected so processes can gather results.

    Raises:
        ValueError: inconsistent arguments (a process id outside [0, P), …) or a coordinator that
            does not answer within ``timeout_s`` seconds.
    """
    if num_processes is not None and int(num_processes) < 1:
        raise ValueError(f"num_processes = {num_processes}: must be ≥ 1")
    if process_id is not None and num_processes is not None and not (
        0 <= int(process_id) < int(num_processes)
    ):
        raise ValueError(
            f"process_id = {process_id}: must be in [0, {num_processes}) for "
            f"{num_processes} processes"
        )
    if coordinator is not None:
        check_coordinator(coordinator)
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    try:
        jax.distributed.initialize(
            coordinator_address=coordinator, num_processes=num_processes,
            process_id=process_id, initialization_timeout=int(timeout_s),
        )
    except Exception as exc:  # the runtime raises several kinds; report one line
        message = " ".join(str(exc).split())[:300]
        raise ValueError(f"coordinator = {coordinator}: could not start the distributed "
                         f"runtime within {timeout_s} s ({message})") from None


def batch_mesh(devices=None) -> Mesh | None:
    """A 1-D mesh over ``devices`` (default: every device of every process); None for one."""
    devices = list(jax.devices() if devices is None else devices)
    if len(devices) <= 1:
        return None
    return Mesh(np.asarray(devices), (AXIS,))


def is_writer() -> bool:
    """Only process 0 writes outputs."""
    return jax.process_index() == 0


def to_global(x: np.ndarray, mesh: Mesh, spec: PartitionSpec) -> jax.Array:
    """A global array from host data that every process holds in full (same on each)."""
    sharding = NamedSharding(mesh, spec)
    if jax.process_count() == 1:
        return jax.block_until_ready(jax.device_put(x, sharding))
    return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])


def to_host(x: jax.Array) -> np.ndarray:
    """The whole of a (possibly multi-process) array as numpy, on every process."""
    if getattr(x, "is_fully_addressable", True):
        return np.asarray(x)
    from jax.experimental import multihost_utils

    return np.asarray(multihost_utils.process_allgather(x, tiled=True))


def devices_from_env() -> int | None:
    """``QCM_JAX_DEVICES`` as an int, or None."""
    value = os.environ.get(ENV_DEVICES)
    if not value:
        return None
    try:
        return int(value)
    except ValueError:
        raise ValueError(f"{ENV_DEVICES} = {value!r}: expected a whole number ≥ 1") from None
