"""Road profiles (paper Fig. 5) and their periodograms against ISO 8608."""

from __future__ import annotations

import math

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D


from qcm_jax.plots._base import (
    ISO8608_N0,
    ISO8608_BOUNDS,
    ISO8608_CLASSES,
    WIDE,
    _color,
    _figure,
    _heading,
    _vector,
    _same_shape,
    _nonempty,
    _unpack,
    _plain_log_ticks,
)

__all__ = ['plot_roads', 'plot_road_psd', 'plot_road_sets', 'plot_road_set_psds']


def plot_roads(profiles, *, title: str = "", measured: bool = False) -> Figure:
    """Road profiles h(x), one stacked panel each with a common height scale (paper Fig. 5).

    Args:
        profiles: list of ``(label, x_m, h_m)``: a class name such as ``"K = 2 (A–B)"``,
            distances ``(n,)`` in m and heights ``(n,)`` in m (eq. 15).
        title: scenario line.
        measured: the profiles are measured roads (the heading then does not say eq. 15).
    """
    profiles = _nonempty("profiles", profiles)
    rows = []
    for i, item in enumerate(profiles):
        label, x, h = _unpack(f"profiles[{i}]", item, 3)
        x = _vector(f"profiles[{i}] x_m", x)
        h = _same_shape(f"profiles[{i}] h_m", h, x.shape, "x_m") * 1e3
        rows.append((str(label), x, h))
    n = len(rows)
    fig = _figure((7.0, 1.1 + 1.45 * n))
    axes = fig.subplots(n, 1, sharex=True, sharey=True, squeeze=False)[:, 0]
    peak = max(float(np.nanmax(np.abs(h))) for _, _, h in rows) or 1.0
    for i, (ax, (label, x, h)) in enumerate(zip(axes, rows)):
        ax.plot(x, h, color=_color(i), lw=0.8)
        ax.axhline(0.0, color="0.6", lw=0.6, zorder=0)
        rms = float(np.sqrt(np.nanmean(h**2)))
        ax.text(
            0.005,
            0.96,
            f"{label}   (RMS {rms:.3g} mm)",
            transform=ax.transAxes,
            ha="left",
            va="top",
            fontsize=9,
            bbox={"boxstyle": "round,pad=0.25", "fc": "white", "ec": "0.7", "alpha": 0.9},
        )
        ax.set_ylabel("h (mm)")
        ax.grid(alpha=0.3)
    # Room above the curves for the panel label, the same for every panel.
    axes[0].set_ylim(-1.08 * peak, 1.45 * peak)
    axes[0].set_xlim(min(r[1][0] for r in rows), max(r[1][-1] for r in rows))
    axes[-1].set_xlabel("distance x (m)")
    _heading(fig, "Road profile h(x), measured" if measured else
             "Road profiles h(x) (eq. 15, paper Fig. 5)", title)
    return fig


def _exponent(rows) -> str:
    """The model lines' exponent for the legend: ², or w = … where a road has another."""
    ws = sorted({r[4] for r in rows})
    return "²" if ws == [2.0] else "^w, w = " + ", ".join(f"{w:g}" for w in ws)


def plot_road_psd(entries, *, title: str = "") -> Figure:
    """Periodograms of road profiles against their ISO 8608 model, with the class bands.

    Args:
        entries: list of ``(label, n_cycles_per_m, psd_m3, gd_n0_m3)`` or of those and the
            model's waviness w (default 2): spatial frequencies ``(m,)`` in cycles/m, the
            one-sided displacement PSD ``(m,)`` in m³ and the model's G_d(n0) in m³; the model
            G_d(n) = G_d(n0)·(n0/n)^w with n0 = 0.1 cycles/m is drawn dashed in the entry's
            colour (the class bands are ISO 8608's, w = 2). Non-positive frequencies and PSD
            values are skipped.
        title: scenario line.
    """
    entries = _nonempty("entries", entries)
    rows = []
    for i, item in enumerate(entries):
        w = 2.0
        if isinstance(item, (list, tuple)) and len(item) == 5:
            *item, w = item
            w = float(w)
        label, n, psd, gd0 = _unpack(f"entries[{i}]", item, 4)
        if not math.isfinite(w):
            raise ValueError(f"entries[{i}] waviness: must be a finite number, got {w}")
        n = _vector(f"entries[{i}] n_cycles_per_m", n)
        psd = _same_shape(f"entries[{i}] psd_m3", psd, n.shape, "n_cycles_per_m")
        gd0 = float(gd0)
        if not gd0 > 0:
            raise ValueError(f"entries[{i}] gd_n0_m3: must be > 0, got {gd0}")
        keep = (n > 0) & (psd > 0) & np.isfinite(psd)
        if not keep.any():
            raise ValueError(f"entries[{i}]: no positive frequency with a positive PSD value")
        rows.append((str(label), n[keep], psd[keep], gd0, w))
    fig = _figure(WIDE)
    ax = fig.subplots()
    for i, (label, n, psd, gd0, w) in enumerate(rows):
        ax.loglog(n, psd, color=_color(i), lw=0.7, alpha=0.75, label=label)
        ends = np.array([n.min(), n.max()])
        ax.loglog(ends, gd0 * (ISO8608_N0 / ends) ** w, color=_color(i), lw=2.0, ls="--")
    ax.autoscale(enable=True, tight=True, axis="x")
    xlo, xhi = ax.get_xlim()
    # A periodogram has deep single-bin dips; limit the view to where almost all points lie.
    every = np.concatenate([r[2] for r in rows])
    lo = min(np.percentile(every, 0.5), min(r[3] * (ISO8608_N0 / xhi) ** r[4] for r in rows)) / 3
    hi = max(every.max(), max(r[3] * (ISO8608_N0 / xlo) ** r[4] for r in rows)) * 3
    grid = np.geomspace(xlo, xhi, 64)
    for gd in ISO8608_BOUNDS:
        ax.loglog(grid, gd * (ISO8608_N0 / grid) ** 2, color="0.55", lw=0.6, zorder=0)
    # Class letters just right of the axes, at the log-middle of each band at the right edge,
    # where they cannot hide a periodogram.
    centres = [ISO8608_BOUNDS[0] / 2] + [2 * b for b in ISO8608_BOUNDS]
    for letter, gd in zip(ISO8608_CLASSES, centres):
        y = gd * (ISO8608_N0 / xhi) ** 2
        if lo < y < hi:
            ax.text(
                1.008,
                y,
                letter,
                transform=ax.get_yaxis_transform(),
                color="0.35",
                fontsize=9,
                fontweight="bold",
                ha="left",
                va="center",
            )
    ax.text(
        1.008,
        1.0,
        "ISO\n8608",
        transform=ax.transAxes,
        color="0.35",
        fontsize=7.5,
        ha="left",
        va="bottom",
    )
    ax.set_xlim(xlo, xhi)
    ax.set_ylim(lo, hi)
    _plain_log_ticks(ax.xaxis)
    ax.set_xlabel("spatial frequency n (cycles/m)")
    ax.set_ylabel("displacement PSD G_d(n) (m³)")
    ax.grid(which="major", alpha=0.25)
    handles = [Line2D([], [], color=_color(i), lw=1.5, label=f"{r[0]}") for i, r in enumerate(rows)]
    handles += [
        Line2D(
            [], [], color="0.2", lw=2.0, ls="--",
            label=f"model G_d(n0)·(n0/n){_exponent(rows)}, n0 = 0.1 cycles/m"
        ),
        Line2D([], [], color="0.55", lw=0.6, label="ISO 8608 class limits A–H"),
    ]
    ax.legend(handles=handles, loc="lower left", fontsize=8.5, framealpha=0.95)
    _heading(fig, "Road displacement PSD: periodogram vs ISO 8608 model", title)
    return fig


# --------------------------------------------------------------------------------------------
# Wheel load (§2.1)
# --------------------------------------------------------------------------------------------


def _set_label(road_set) -> str:
    seeds = road_set.seeds
    return road_set.label if len(seeds) == 1 else f"{road_set.label}, seed {seeds[0]}"


def plot_road_sets(sets, *, title: str = "") -> Figure:
    """:func:`plot_roads` of :func:`qcm_jax.descriptors.road_sets`' roads: the first seed's
    profile of each (its label names the seed when there are several)."""
    sets = list(sets)
    return plot_roads([(_set_label(rs), rs.x, rs.heights[0]) for rs in sets], title=title,
                      measured=bool(sets) and all(rs.measured for rs in sets))


def plot_road_set_psds(sets, *, title: str = "") -> Figure:
    """:func:`plot_road_psd` of :func:`qcm_jax.descriptors.road_sets`' roads: each set's
    periodogram (averaged over its seeds) against its model's G_d(n0)."""
    return plot_road_psd([(rs.label, rs.psd_n, rs.psd, rs.model_gd_n0, rs.model_waviness)
                          for rs in sets], title=title)
