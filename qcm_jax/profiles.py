"""Measured roads: longitudinal profiles read from files and resampled to the time grid.

A measured road is the height h (m) at stations x (m), any spacing, from a CSV file (columns
``x`` and ``h``) or an ASAM OpenCRG file (``.crg``, through the optional ``pyopencrg``
package: ``pip install 'qcm-jax[crg]'``), taking the long section at a lateral offset v (the
reference line, v = 0, by default). It replaces the synthetic eq. 15 road: a
:class:`~qcm_jax.types.RoadSpec` whose ``profile`` is set (:func:`with_profile`) makes
:func:`qcm_jax.road.road_samples` return the profile, so every simulation, trajectory and
objective drives it. The road seeds then mean nothing: every seed is the same road.

Sampling. The car at speed v meets the station x_0 + k·v·dt at t_k = k·dt, k = 0 … M with
M = ⌊(x_last − x_0)/(v·dt)⌋; the height there is interpolated linearly between the file's
points (:func:`profile_samples`). A measured road is not periodic: with ``transient =
"discard"`` the first ``settle_time`` seconds of it are driven but not measured.

Every defect of a file is an :class:`~qcm_jax.errors.InputError` of one line that names the
file, the line and the column (or, for a .crg file, the station u).
"""

from __future__ import annotations

import csv
import functools
import hashlib
import math
import os
from pathlib import Path

import jax
import numpy as np

from qcm_jax.errors import InputError
from qcm_jax.types import RoadSpec

__all__ = ["RoadProfile", "read_profile", "read_csv_profile", "read_crg_profile",
           "profile_grid", "profile_samples", "with_profile", "check_profile", "COLUMNS",
           "CRG_HINT"]

COLUMNS = ("x", "h")  # a road file's columns: station (m), height (m)
CRG_HINT = "pip install 'qcm-jax[crg]'"


class RoadProfile:
    """A longitudinal road profile: heights ``h`` (m) at strictly increasing stations ``x`` (m).

    Immutable, compared and hashed by its numbers (so a scenario holding it can key a cache
    or select a compiled program), and a pytree without leaves: it travels through ``jax.jit``
    as static structure, never as data.

    Attributes:
        x: ``(P,)`` float64 stations, m, strictly increasing, P ≥ 2.
        h: ``(P,)`` float64 heights, m.
        source: where it came from (a file name), for messages and titles.
    """

    __slots__ = ("x", "h", "source", "_digest")

    def __init__(self, x, h, source: str = "profile"):
        x = np.array(x, dtype=np.float64).reshape(-1)
        h = np.array(h, dtype=np.float64).reshape(-1)
        _check_points(x, h, str(source), lambda i: f"point {i + 1}")
        x.setflags(write=False)
        h.setflags(write=False)
        object.__setattr__(self, "x", x)
        object.__setattr__(self, "h", h)
        object.__setattr__(self, "source", str(source))
        object.__setattr__(self, "_digest", hashlib.sha256(x.tobytes() + h.tobytes()).digest())

    def __setattr__(self, name, value):
        raise AttributeError("RoadProfile is immutable")

    @property
    def length(self) -> float:
        """x_last − x_0, m."""
        return float(self.x[-1] - self.x[0])

    def __hash__(self) -> int:
        return hash(self._digest)

    def __eq__(self, other) -> bool:
        return isinstance(other, RoadProfile) and self._digest == other._digest

    def __repr__(self) -> str:
        return f"RoadProfile({self.source!r}, {self.x.size} points, {self.length:g} m)"


jax.tree_util.register_pytree_node(RoadProfile, lambda p: ((), p), lambda p, _: p)


def _check_points(x: np.ndarray, h: np.ndarray, source: str, where) -> None:
    """NaN/inf, fewer than 2 points, x not strictly increasing: one line naming the point
    (``where(i)`` says where point i is: a file's line, a station)."""
    if x.shape != h.shape:
        raise InputError(f"{source}: {x.size} stations but {h.size} heights")
    if x.size < 2:
        raise InputError(f"{source}: {x.size} point(s); a road needs at least 2 (x, h) points")
    for name, values in (("x", x), ("h", h)):
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            raise InputError(f"{source}: {where(bad[0])}, {name} = {values[bad[0]]}: must be a "
                             "finite number (m)")
    step = np.flatnonzero(np.diff(x) <= 0)
    if step.size:
        i = step[0] + 1
        raise InputError(f"{source}: {where(i)}, x = {x[i]:.10g} m is not above the previous "
                         f"x = {x[i - 1]:.10g} m: the stations must increase strictly")


def read_profile(path, *, crg_v: float = 0.0) -> RoadProfile:
    """The profile in ``path``: ``.crg`` through :func:`read_crg_profile` (long section at the
    lateral offset ``crg_v``, m), anything else as CSV (:func:`read_csv_profile`).

    Read once per file version (cached on the path, its size and modification time).
    """
    p = Path(path)
    try:
        stat = p.stat()
    except OSError:
        raise InputError(f"{path}: no such road file") from None
    if p.is_dir():
        raise InputError(f"{path}: is a folder; expected a road file (CSV x,h or .crg)")
    return _read_cached(str(p.resolve()), str(path), stat.st_size, stat.st_mtime_ns,
                        float(crg_v))


@functools.lru_cache(maxsize=8)
def _read_cached(resolved: str, shown: str, _size: int, _mtime: int, crg_v: float):
    if resolved.lower().endswith(".crg"):
        return read_crg_profile(resolved, v=crg_v, name=shown)
    if crg_v != 0.0:
        raise InputError(f"crg_v = {crg_v:g}: a lateral offset needs a .crg road file, "
                         f"{shown} is CSV")
    return read_csv_profile(resolved, name=shown)


def read_csv_profile(path, *, name: str | None = None) -> RoadProfile:
    """A CSV road: a header naming the columns ``x`` and ``h`` (m, any order), then one point
    per line, any spacing. Lines starting with ``#`` and blank lines are skipped.

    Raises:
        InputError: one line naming the file, the line and the column: no header, an unknown
            or missing column, a value that is not a finite number, x not strictly
            increasing, fewer than 2 points.
    """
    name = str(path) if name is None else name
    try:
        with open(path, newline="", encoding="utf-8") as f:
            rows = [(i, r) for i, r in enumerate(csv.reader(f), 1)
                    if r and not (len(r) == 1 and not r[0].strip())
                    and not r[0].lstrip().startswith("#")]
    except UnicodeDecodeError:
        raise InputError(f"{name}: not a text file; expected CSV with columns x,h") from None
    except (OSError, csv.Error) as err:
        raise InputError(f"{name}: cannot be read as CSV ({err})") from None
    if not rows:
        raise InputError(f"{name}: empty; expected a header line 'x,h' and (x, h) points")
    line, header = rows[0]
    header = [c.strip() for c in header]
    for j, col in enumerate(header, 1):
        if col not in COLUMNS:
            if _is_number(col):
                raise InputError(f"{name}:{line}: no header; the first line must name the "
                                 "columns x,h (station and height, m)")
            raise InputError(f"{name}:{line}: column {j} {col!r}: unknown; a road file has "
                             "the columns x (m) and h (m)")
    for col in COLUMNS:
        if header.count(col) != 1:
            how = "missing" if col not in header else "given twice"
            raise InputError(f"{name}:{line}: column {col!r} {how}; a road file has the "
                             "columns x (m) and h (m)")
    jx, jh = header.index("x"), header.index("h")
    data = np.empty((len(rows) - 1, 2))
    lines = np.empty(len(rows) - 1, np.int64)
    for r, (line, cells) in enumerate(rows[1:]):
        if len(cells) != len(header):
            raise InputError(f"{name}:{line}: {len(cells)} values, the header names "
                             f"{len(header)} columns")
        for c, j in enumerate((jx, jh)):
            try:
                data[r, c] = float(cells[j])
            except ValueError:
                raise InputError(f"{name}:{line}: column {j + 1} ({header[j]}) = "
                                 f"{cells[j].strip()!r}: not a number") from None
        lines[r] = line

    def where(i):
        return f"line {lines[i]}"

    _check_points(data[:, 0], data[:, 1], name, where)
    return RoadProfile(data[:, 0], data[:, 1], source=name)


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def read_crg_profile(path, *, v: float = 0.0, name: str | None = None) -> RoadProfile:
    """The long section of an OpenCRG road at lateral offset ``v`` (m, positive to the left;
    0 = the reference line), absolute heights with the modifiers applied (what a simulator
    sees), through ``pyopencrg``.

    Raises:
        InputError: ``pyopencrg`` missing (with the command that installs it), a file it
            refuses, ``v`` outside the road's width, a station without a height.
    """
    name = str(path) if name is None else name
    try:
        import pyopencrg
    except ImportError:
        raise InputError(f"{name}: reading OpenCRG (.crg) files needs the optional package "
                         f"pyopencrg: {CRG_HINT}") from None
    v = float(v)
    if not math.isfinite(v):
        raise InputError(f"crg_v = {v}: must be a finite lateral offset, m")
    try:
        road = pyopencrg.read(os.fspath(path), apply_mods=True)
    except Exception as err:  # pyopencrg's CrgCheckError, a parse error: the file's fault
        reason = " ".join(str(err).split())[:200]
        raise InputError(f"{name}: not a readable OpenCRG file ({reason})") from None
    v_lo, v_hi = float(np.min(road.v)), float(np.max(road.v))
    if not v_lo <= v <= v_hi:
        raise InputError(f"crg_v = {v:g} m: outside the road in {name}, whose lateral "
                         f"positions run from {v_lo:g} to {v_hi:g} m")
    u, z = (np.asarray(a, np.float64) for a in road.long_section(v=v))

    def where(i):
        return f"station u = {u[i]:.6g} m (v = {v:g} m)"

    _check_points(u, z, name, where)
    return RoadProfile(u, z, source=name)


def with_profile(spec: RoadSpec, profile: RoadProfile | None) -> RoadSpec:
    """``spec`` driving ``profile`` (its ``length`` set to the profile's), or ``spec`` itself
    without a profile."""
    if profile is None:
        return spec
    return spec._replace(profile=profile, length=profile.length)


def profile_grid(profile: RoadProfile, speed: float, dt: float) -> tuple[int, float]:
    """(M, M·v·dt): the last sample index at this speed and the length driven, m."""
    # The stations of a file written from this grid (x_k = k·dt·v) read back to M exactly.
    steps = max(int(math.floor(profile.length / (float(speed) * float(dt)) + 1e-6)), 0)
    return steps, steps * float(speed) * float(dt)


def profile_samples(profile: RoadProfile, speed: float, dt: float) -> np.ndarray:
    """Heights under the tyre at t_k = k·dt, k = 0 … M: the profile at x_0 + k·dt·v,
    interpolated linearly. ``(M + 1,)`` float64, m.

    This is the measured road's row of road samples for a scenario (what
    :func:`qcm_jax.road.road_samples` returns for each seed when ``spec.profile`` is set).
    """
    n_steps, _ = profile_grid(profile, speed, dt)
    stations = profile.x[0] + (np.arange(n_steps + 1) * float(dt)) * float(speed)
    return np.interp(stations, profile.x, profile.h)


def check_profile(profile: RoadProfile, speed: float, dt: float, vehicle=None,
                  settle_time: float = 0.0) -> None:
    """The measured road is long enough at this speed: at least one time step, and (given
    the vehicle) a measured window (after ``settle_time`` s of lead-in) of at least one
    wheel-hop period. The hop frequency is taken at k_s = 0, √(k_p/m_p)/2π, the lowest any
    design has, so the check holds for every design. InputError naming the file otherwise.
    """
    n_steps, length = profile_grid(profile, speed, dt)
    if n_steps < 1:
        raise InputError(f"{profile.source}: {profile.length:g} m of road is shorter than one "
                         f"time step at {speed:g} m/s (v·dt = {speed * dt:g} m)")
    if vehicle is None:
        return
    try:
        hop_hz = math.sqrt(float(vehicle.tyre_stiffness) / float(vehicle.unsprung_mass)) \
            / (2 * math.pi)
    except (TypeError, jax.errors.ConcretizationTypeError):
        return  # a traced vehicle: nothing to check against
    measured = n_steps * dt - float(settle_time)
    if not measured >= 1.0 / hop_hz:
        lead = f" after the {settle_time:g} s lead-in" if settle_time else ""
        raise InputError(
            f"{profile.source}: {length:.6g} m of road at {speed:g} m/s leaves "
            f"{max(measured, 0.0):.4g} s{lead}, shorter than one wheel-hop period "
            f"({1 / hop_hz:.4g} s at {hop_hz:.3g} Hz); use a longer road or a lower speed")
