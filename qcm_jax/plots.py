"""Figures: road profiles, spectra, wheel load, frequency responses, sweeps, maps, Pareto fronts.

Every function takes plain NumPy arrays (results are computed elsewhere and passed in; this module
never runs a simulation) and returns a :class:`matplotlib.figure.Figure` built with the
object-oriented API, so it works headless and in threads (no pyplot state). Save it with
``qcm_jax.io.save_figure(fig, path, dpi=150)``.

Conventions shared by all figures:

- ``title`` is the scenario line (for example ``"K = 2, v = 30 m/s, L = 250 m, 32 road seeds"``);
  it is printed under the figure's own heading, which names the quantity and the paper figure.
- The paper's thresholds are drawn and labelled: 0.315 m/s² ("comfortable", ISO 2631 / Table 1)
  and 625 N (F_dyn ≤ 25 % of F_stat, i.e. safety margin R ≥ 0.75, eqs. 3 and 19).
- Categorical colours are the Okabe–Ito colour-blind-safe palette; ordered families (damping
  ratios) use viridis.
- Shape errors raise ``ValueError`` naming the argument before anything is drawn.
"""

from __future__ import annotations

import re
from collections.abc import Sequence

import numpy as np
from matplotlib import colors as mcolors
from matplotlib import patheffects
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Rectangle
from matplotlib.ticker import FuncFormatter, MaxNLocator, NullFormatter

from qcm_jax.criteria import COMFORT_BOUNDS, COMFORT_LIMIT, SAFE_MARGIN

__all__ = [
    "FDYN_LIMIT",
    "plot_design_map",
    "plot_design_maps",
    "plot_frequency_response",
    "plot_history",
    "plot_metric_vs_fn",
    "plot_pareto",
    "plot_road_psd",
    "plot_roads",
    "plot_scaling",
    "plot_wheel_load",
]

FDYN_LIMIT = 625.0  # N: eq. 19, 25 % of the paper's F_stat = 250 kg · 10 m/s²
ISO8608_N0 = 0.1  # cycles/m, reference spatial frequency of ISO 8608
# Upper limits of ISO 8608 classes A … G: G_d(n0) = 32e-6 · 4^j m³, j = 0 … 6.
ISO8608_BOUNDS = tuple(32e-6 * 4.0**j for j in range(7))
ISO8608_CLASSES = "ABCDEFGH"

# Okabe & Ito (2008): distinguishable under the common colour-vision deficiencies. Yellow is
# left out: it vanishes on white.
PALETTE = ("#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#000000")
THRESHOLD_COLOR = "#B2182B"
FEASIBLE_COLOR = "#009E73"
WIDE = (7.0, 4.5)  # inches: one panel, reads well at report width

ACC_LABEL = "RMS sprung-mass acceleration (m/s²)"
FDYN_LABEL = "RMS dynamic tyre force F_dyn (N)"
FN_LABEL = "natural frequency f_ns (Hz)"
XI_LABEL = "damping ratio ξ_s (–)"


# --------------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------------


def _color(i: int) -> str:
    return PALETTE[i % len(PALETTE)]


def _figure(figsize: tuple[float, float]) -> Figure:
    return Figure(figsize=figsize, layout="constrained")


def _heading(fig: Figure, heading: str, title: str) -> None:
    text = f"{heading}\n{title}" if title else heading
    fig.suptitle(text, fontsize=11)


def _vector(name: str, value, *, allow_complex: bool = False) -> np.ndarray:
    arr = np.asarray(value)
    if arr.ndim != 1 or arr.size == 0:
        raise ValueError(f"{name}: expected a non-empty 1-D array, got shape {arr.shape}")
    if np.iscomplexobj(arr) and not allow_complex:
        raise ValueError(f"{name}: expected real values, got dtype {arr.dtype}")
    return arr if allow_complex else arr.astype(np.float64)


def _same_shape(name: str, value, shape: tuple[int, ...], what: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(f"{name}: shape {arr.shape} does not match {what} {shape}")
    return arr


def _nonempty(name: str, items) -> list:
    items = list(items)
    if not items:
        raise ValueError(f"{name}: expected at least one entry, got none")
    return items


def _unpack(name: str, item, n: int) -> tuple:
    if not isinstance(item, Sequence) or isinstance(item, str) or len(item) != n:
        raise ValueError(f"{name}: expected a tuple of {n} items, got {item!r:.80}")
    return tuple(item)


def _positive_range(*arrays: np.ndarray) -> tuple[float, float] | None:
    vals = np.concatenate([np.ravel(a) for a in arrays])
    vals = vals[np.isfinite(vals) & (vals > 0)]
    if vals.size == 0:
        return None
    return float(vals.min()), float(vals.max())


def _threshold_line(
    ax: Axes, value: float, text: str, *, horizontal: bool = True, side: str = "right"
) -> Line2D:
    """A bold threshold line with its label written on it (so no legend entry is needed).

    ``side`` puts the label at the right/left end of a horizontal line, or the top/bottom end
    of a vertical one.
    """
    halo = [patheffects.withStroke(linewidth=3, foreground="white")]
    style = {"color": THRESHOLD_COLOR, "fontsize": 8.5, "zorder": 6, "path_effects": halo}
    if horizontal:
        line = ax.axhline(value, color=THRESHOLD_COLOR, lw=1.6, ls="--", zorder=4)
        at, ha = (0.99, "right") if side == "right" else (0.01, "left")
        ax.text(at, value, text, transform=ax.get_yaxis_transform(), ha=ha, va="bottom", **style)
    else:
        line = ax.axvline(value, color=THRESHOLD_COLOR, lw=1.6, ls="--", zorder=4)
        at, va = (0.99, "top") if side == "top" else (0.01, "bottom")
        ax.text(
            value,
            at,
            text,
            transform=ax.get_xaxis_transform(),
            ha="right",
            va=va,
            rotation=90,
            **style,
        )
    line.set_gid("threshold")
    line.set_label("_threshold")
    return line


def _quiet_side(x: np.ndarray, curves: np.ndarray, value: float, log: bool) -> str:
    """The end ("left" or "right") of a horizontal line at ``value`` with fewer curve points
    close to it, so that the line's label is not written over data."""
    y = np.log10(np.where(curves > 0, curves, np.nan)) if log else curves
    ref = np.log10(value) if log else value
    scale = np.nanmax(y) - np.nanmin(y) if np.isfinite(y).any() else 1.0
    near = np.abs(y - ref) < 0.12 * (scale or 1.0)
    span = x.max() - x.min()
    left = near[..., x < x.min() + 0.45 * span].sum()
    right = near[..., x > x.max() - 0.45 * span].sum()
    return "left" if left < right else "right"


def _plain_log_ticks(axis) -> None:
    # 0.01, 0.1, 1, 10 read faster than 10⁻², 10⁻¹, 10⁰, 10¹ for frequencies.
    axis.set_major_formatter(FuncFormatter(lambda value, _pos: f"{value:g}"))


def _outside_legend(ax: Axes, handles=None, **kwargs):
    # Right of the axes: a legend there never hides a curve; constrained layout makes room.
    if handles is None:
        return ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8.5, **kwargs)
    return ax.legend(
        handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8.5, **kwargs
    )


# --------------------------------------------------------------------------------------------
# Roads (§2.4)
# --------------------------------------------------------------------------------------------


def plot_roads(profiles, *, title: str = "") -> Figure:
    """Road profiles h(x), one stacked panel each with a common height scale (paper Fig. 5).

    Args:
        profiles: list of ``(label, x_m, h_m)``: a class name such as ``"K = 2 (A–B)"``,
            distances ``(n,)`` in m and heights ``(n,)`` in m (eq. 15).
        title: scenario line.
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
    _heading(fig, "Road profiles h(x) (eq. 15, paper Fig. 5)", title)
    return fig


def plot_road_psd(entries, *, title: str = "") -> Figure:
    """Periodograms of road profiles against their ISO 8608 model, with the class bands.

    Args:
        entries: list of ``(label, n_cycles_per_m, psd_m3, gd_n0_m3)``: spatial frequencies
            ``(m,)`` in cycles/m, the one-sided displacement PSD ``(m,)`` in m³ and the model's
            G_d(n0) in m³; the model G_d(n) = G_d(n0)·(n0/n)² with n0 = 0.1 cycles/m is drawn
            dashed in the entry's colour. Non-positive frequencies and PSD values are skipped.
        title: scenario line.
    """
    entries = _nonempty("entries", entries)
    rows = []
    for i, item in enumerate(entries):
        label, n, psd, gd0 = _unpack(f"entries[{i}]", item, 4)
        n = _vector(f"entries[{i}] n_cycles_per_m", n)
        psd = _same_shape(f"entries[{i}] psd_m3", psd, n.shape, "n_cycles_per_m")
        gd0 = float(gd0)
        if not gd0 > 0:
            raise ValueError(f"entries[{i}] gd_n0_m3: must be > 0, got {gd0}")
        keep = (n > 0) & (psd > 0) & np.isfinite(psd)
        if not keep.any():
            raise ValueError(f"entries[{i}]: no positive frequency with a positive PSD value")
        rows.append((str(label), n[keep], psd[keep], gd0))
    fig = _figure(WIDE)
    ax = fig.subplots()
    for i, (label, n, psd, gd0) in enumerate(rows):
        ax.loglog(n, psd, color=_color(i), lw=0.7, alpha=0.75, label=label)
        ends = np.array([n.min(), n.max()])
        ax.loglog(ends, gd0 * (ISO8608_N0 / ends) ** 2, color=_color(i), lw=2.0, ls="--")
    ax.autoscale(enable=True, tight=True, axis="x")
    xlo, xhi = ax.get_xlim()
    # A periodogram has deep single-bin dips; limit the view to where almost all points lie.
    every = np.concatenate([r[2] for r in rows])
    lo = min(np.percentile(every, 0.5), min(r[3] * (ISO8608_N0 / xhi) ** 2 for r in rows)) / 3
    hi = max(every.max(), max(r[3] * (ISO8608_N0 / xlo) ** 2 for r in rows)) * 3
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
            [], [], color="0.2", lw=2.0, ls="--", label="model G_d(n0)·(n0/n)², n0 = 0.1 cycles/m"
        ),
        Line2D([], [], color="0.55", lw=0.6, label="ISO 8608 class limits A–H"),
    ]
    ax.legend(handles=handles, loc="lower left", fontsize=8.5, framealpha=0.95)
    _heading(fig, "Road displacement PSD: periodogram vs ISO 8608 model", title)
    return fig


# --------------------------------------------------------------------------------------------
# Wheel load (§2.1)
# --------------------------------------------------------------------------------------------


def plot_wheel_load(t_s, fdyn_n, f_static_n: float, *, title: str = "") -> Figure:
    """Wheel load F_wheel = F_stat + F_dyn against time, with the RMS band (paper Fig. 1).

    Args:
        t_s: times ``(n,)`` in s.
        fdyn_n: dynamic tyre force ``(n,)`` in N (eq. 4, positive = more load).
        f_static_n: static wheel load F_stat in N.
        title: scenario line.

    The lower panel shows F_dyn alone with ±RMS and the safe limit ±25 % F_stat (R = 0.75,
    eq. 3); a zero line "lift-off" is drawn when the load comes within 20 % of zero.
    """
    t = _vector("t_s", t_s)
    fdyn = _same_shape("fdyn_n", fdyn_n, t.shape, "t_s")
    f_stat = float(f_static_n)
    if not f_stat > 0:
        raise ValueError(f"f_static_n: must be > 0 N, got {f_static_n}")
    rms = float(np.sqrt(np.nanmean(fdyn**2)))
    limit = (1.0 - SAFE_MARGIN) * f_stat
    wheel = f_stat + fdyn
    fig = _figure((7.0, 5.6))
    top, bottom = fig.subplots(2, 1, sharex=True, height_ratios=(2.2, 1.0))
    top.plot(t, wheel, color=_color(0), lw=0.8, label="F_wheel = F_stat + F_dyn")
    top.axhline(f_stat, color="0.15", lw=1.3, label=f"F_stat = {f_stat:.0f} N")
    top.axhspan(f_stat - rms, f_stat + rms, color=_color(4), alpha=0.15, lw=0)
    for sign in (-1, 1):
        top.axhline(
            f_stat + sign * rms,
            color=_color(1),
            lw=1.2,
            ls="--",
            label=f"F_stat ± RMS(F_dyn) = ± {rms:.0f} N" if sign > 0 else None,
        )
    if np.nanmin(wheel) < 0.2 * f_stat:
        top.axhline(0.0, color="0.0", lw=1.6, ls=":", label="lift-off (F_wheel = 0)")
    top.set_ylabel("wheel load F_wheel (N)")
    top.grid(alpha=0.3)

    bottom.plot(t, fdyn, color=_color(0), lw=0.6)
    for sign in (-1, 1):
        bottom.axhline(sign * rms, color=_color(1), lw=1.2, ls="--")
        line = bottom.axhline(sign * limit, color=THRESHOLD_COLOR, lw=1.5, ls="-.")
        line.set_gid("threshold")
    bottom.axhline(0.0, color="0.6", lw=0.6, zorder=0)
    span = max(float(np.nanmax(np.abs(fdyn))), 1.1 * limit)
    bottom.set_ylim(-1.1 * span, 1.1 * span)
    bottom.set_ylabel("F_dyn (N)")
    bottom.set_xlabel("time t (s)")
    bottom.set_xlim(t[0], t[-1])
    bottom.grid(alpha=0.3)

    handles, _ = top.get_legend_handles_labels()
    handles.append(
        Line2D(
            [],
            [],
            color=THRESHOLD_COLOR,
            lw=1.5,
            ls="-.",
            label=f"safe RMS limit ± 25 % F_stat = ± {limit:.0f} N (R = 0.75)",
        )
    )
    margin = 1.0 - rms / f_stat
    fig.legend(handles=handles, loc="outside lower center", ncols=2, fontsize=8.5)
    verdict = "safe" if rms <= limit else "unsafe"
    _heading(
        fig, f"Wheel load (paper Fig. 1): R = 1 − F_dyn/F_stat = {margin:.3f} ({verdict})", title
    )
    return fig


# --------------------------------------------------------------------------------------------
# Frequency responses
# --------------------------------------------------------------------------------------------


def plot_frequency_response(freq_hz, responses, *, modes=None, title: str = "") -> Figure:
    """|H| of sprung-mass acceleration and dynamic tyre force per unit road displacement.

    Args:
        freq_hz: temporal frequencies ``(m,)`` in Hz (> 0 for the log axis).
        responses: list of ``(label, h_acc, h_fdyn)``, each ``(m,)``: complex responses or
            magnitudes in (m/s²)/m and N/m; the modulus is plotted.
        modes: optional list of ``(label, f_bounce_hz, f_hop_hz)``, matched to ``responses`` by
            position for the colour; drawn as dotted vertical lines.
        title: scenario line.
    """
    f = _vector("freq_hz", freq_hz)
    responses = _nonempty("responses", responses)
    rows = []
    for i, item in enumerate(responses):
        label, h_acc, h_fdyn = _unpack(f"responses[{i}]", item, 3)
        mags = []
        for part, h in (("h_acc", h_acc), ("h_fdyn", h_fdyn)):
            h = np.abs(np.asarray(h))
            if h.shape != f.shape:
                raise ValueError(
                    f"responses[{i}] {part}: shape {h.shape} does not match freq_hz {f.shape}"
                )
            mags.append(h)
        rows.append((str(label), *mags))
    mode_rows = []
    for i, item in enumerate(modes or ()):
        label, fb, fh = _unpack(f"modes[{i}]", item, 3)
        mode_rows.append((str(label), float(fb), float(fh)))

    fig = _figure((7.0, 6.4))
    ax_acc, ax_f = fig.subplots(2, 1, sharex=True)
    keep = f > 0
    for i, (label, h_acc, h_fdyn) in enumerate(rows):
        ax_acc.loglog(f[keep], h_acc[keep], color=_color(i), lw=1.5, label=label)
        ax_f.loglog(f[keep], h_fdyn[keep], color=_color(i), lw=1.5, label=label)
    for ax in (ax_acc, ax_f):
        ax.axvspan(4.0, 8.0, color="0.5", alpha=0.14, lw=0, zorder=0)
        ax.grid(which="both", alpha=0.2)
    ax_f.set_xlim(f[keep].min(), f[keep].max())
    _plain_log_ticks(ax_f.xaxis)
    for i, (label, fb, fh) in enumerate(mode_rows):
        for ax in (ax_acc, ax_f):
            for fm in (fb, fh):
                ax.axvline(fm, color=_color(i), lw=1.1, ls=":", zorder=1)
        for fm, name in ((fb, "bounce"), (fh, "hop")):
            ax_f.text(
                fm,
                0.03 + 0.1 * i,
                f" {name} {fm:.2g} Hz",
                transform=ax_f.get_xaxis_transform(),
                color=_color(i),
                fontsize=7.5,
                ha="left",
                va="bottom",
                path_effects=[patheffects.withStroke(linewidth=2.5, foreground="white")],
            )
    ax_acc.set_ylabel("|H_acc| ((m/s²)/m)")
    ax_f.set_ylabel("|H_Fdyn| (N/m)")
    ax_f.set_xlabel("frequency f (Hz)")
    handles, _ = ax_acc.get_legend_handles_labels()
    handles.append(Patch(color="0.5", alpha=0.25, label="4–8 Hz: stomach\nresonance (§2.2)"))
    if mode_rows:
        handles.append(Line2D([], [], color="0.3", lw=1.1, ls=":", label="bounce / hop\nfrequency"))
    _outside_legend(ax_acc, handles)
    _heading(fig, "Frequency response per unit road displacement", title)
    return fig


# --------------------------------------------------------------------------------------------
# Sweeps over natural frequency (§3.1)
# --------------------------------------------------------------------------------------------


def _comfort_levels(ax: Axes) -> list[float]:
    """Faint ISO 2631 level boundaries above the comfort limit; returns those drawn."""
    lo, hi = ax.get_ylim()
    drawn = [b for b in COMFORT_BOUNDS[1:] if lo < b < hi]
    for bound in drawn:
        ax.axhline(bound, color="0.55", lw=0.8, ls=":", zorder=0)
    return drawn


def plot_metric_vs_fn(
    fn_hz,
    xi_values,
    mean,
    *,
    lo=None,
    hi=None,
    metric: str = "acc",
    title: str = "",
    threshold: float | None = None,
    threshold_label: str | None = None,
    band_label: str = "band: 5–95 % over road seeds",
) -> Figure:
    """RMS acceleration (paper Fig. 6) or dynamic tyre force (Fig. 7) against f_ns, per ξ_s.

    Args:
        fn_hz: natural frequencies f_ns ``(n_fn,)`` in Hz.
        xi_values: damping ratios ξ_s ``(n_xi,)``.
        mean: the metric ``(n_xi, n_fn)``: m/s² for ``metric="acc"``, N for ``"fdyn"``.
        lo, hi: optional ``(n_xi, n_fn)`` lower and upper edges of a Monte Carlo band (for
            example the 5 % and 95 % quantiles over road seeds), both or neither.
        metric: ``"acc"`` or ``"fdyn"``; picks the axis label and the default threshold
            (0.315 m/s², ISO 2631; 625 N, eq. 19).
        threshold, threshold_label: override the threshold value and its text.
        band_label: legend text of the band.

    The F_dyn axis is logarithmic when the plotted values span more than two decades (below
    1 Hz F_dyn grows steeply), linear otherwise.
    """
    if metric not in ("acc", "fdyn"):
        raise ValueError(f"metric: must be 'acc' or 'fdyn', got {metric!r}")
    fn = _vector("fn_hz", fn_hz)
    xi = _vector("xi_values", xi_values)
    shape = (xi.size, fn.size)
    mean = _same_shape("mean", mean, shape, "(len(xi_values), len(fn_hz))")
    if (lo is None) != (hi is None):
        raise ValueError("lo, hi: give both band edges or neither")
    band = lo is not None
    if band:
        lo = _same_shape("lo", lo, shape, "mean")
        hi = _same_shape("hi", hi, shape, "mean")
    if metric == "acc":
        ylabel, default = ACC_LABEL, COMFORT_LIMIT
        default_text = "comfort limit {:g} m/s² (ISO 2631, Table 1)"
        heading = "Comfort: RMS sprung-mass acceleration vs natural frequency (paper Fig. 6)"
    else:
        ylabel, default = FDYN_LABEL, FDYN_LIMIT
        default_text = "safety limit {:g} N (R = 0.75, eq. 19)"
        heading = "Safety: RMS dynamic tyre force vs natural frequency (paper Fig. 7)"
    threshold = default if threshold is None else float(threshold)
    text = threshold_label if threshold_label is not None else default_text.format(threshold)

    fig = _figure(WIDE)
    ax = fig.subplots()
    cmap = _sequence_cmap()
    shades = cmap(np.linspace(0.0, 1.0, xi.size)) if xi.size > 1 else [cmap(0.0)]
    order = np.argsort(fn)
    for k in range(xi.size):
        if band:
            ax.fill_between(
                fn[order], lo[k, order], hi[k, order], color=shades[k], alpha=0.18, lw=0
            )
        ax.plot(fn[order], mean[k, order], color=shades[k], lw=1.7, label=f"ξ_s = {xi[k]:g}")
    span = _positive_range(mean, *((lo, hi) if band else ()))
    if metric == "fdyn" and span is not None and span[1] > 100 * span[0]:
        ax.set_yscale("log")
    elif span is not None or np.isfinite(mean).any():
        ax.set_ylim(bottom=0.0)
    ylo, yhi = ax.get_ylim()
    log = ax.get_yscale() == "log"
    if threshold >= yhi:
        ax.set_ylim(ylo, threshold * (1.5 if log else 1.08))
    finite_fn = np.isfinite(fn)
    _threshold_line(
        ax, threshold, text, side=_quiet_side(fn[finite_fn], mean[:, finite_fn], threshold, log)
    )
    levels = _comfort_levels(ax) if metric == "acc" else []
    ax.set_xlim(np.nanmin(fn), np.nanmax(fn))
    ax.set_xlabel(FN_LABEL)
    ax.set_ylabel(ylabel)
    ax.grid(which="major", alpha=0.3)
    handles, _ = ax.get_legend_handles_labels()
    if band:
        handles.append(Patch(color="0.45", alpha=0.3, label=band_label.replace(": ", ":\n", 1)))
    if levels:
        names = ", ".join(f"{b:g}" for b in levels)
        handles.append(
            Line2D(
                [],
                [],
                color="0.55",
                lw=0.8,
                ls=":",
                label=f"ISO 2631 levels\n(Table 1): {names} m/s²",
            )
        )
    _outside_legend(ax, handles, title="mean over seeds" if band else None, title_fontsize=8.5)
    _heading(fig, heading, title)
    return fig


def _sequence_cmap():
    # viridis without its pale yellow end, which is hard to see on white.
    from matplotlib import colormaps

    base = colormaps["viridis"]
    return mcolors.LinearSegmentedColormap.from_list("viridis_dark", base(np.linspace(0, 0.85, 64)))


# --------------------------------------------------------------------------------------------
# Design maps over (f_ns, ξ_s)
# --------------------------------------------------------------------------------------------


def _grid_inputs(fn_hz, xi, values, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    fn = _vector("fn_hz", fn_hz)
    xi = _vector("xi", xi)
    vals = _same_shape(name, values, (fn.size, xi.size), "(len(fn_hz), len(xi))")
    if fn.size < 2 or xi.size < 2:
        raise ValueError(
            f"fn_hz, xi: a map needs at least 2 values of each, got {fn.size}, {xi.size}"
        )
    return fn, xi, vals


def _units(label: str) -> str:
    """The units in a label's final parentheses: "RMS force (N)" → "N"; "" if none."""
    match = re.search(r"\(([^()]*)\)\s*$", label)
    return match.group(1) if match else ""


def _hatch(ax: Axes, fn: np.ndarray, xi: np.ndarray, inside: np.ndarray, hatch: str, color: str):
    """Hatch where ``inside`` (n_xi, n_fn) is true, in ``color``."""
    mask = np.where(np.isfinite(inside), inside.astype(float), 0.0)
    if not mask.any():
        return
    cs = ax.contourf(fn, xi, mask, levels=[0.5, 1.5], colors="none", hatches=[hatch])
    # Hatches take the edge colour; no edge is stroked at zero width.
    cs.set_edgecolor(color)
    cs.set_linewidth(0.0)


def _draw_map(
    fig: Figure,
    ax: Axes,
    fn: np.ndarray,
    xi: np.ndarray,
    vals: np.ndarray,
    *,
    threshold: float,
    label: str,
    region_label: str,
    cmap: str,
    log: bool,
) -> list:
    grid = vals.T  # contour wants (n_y, n_x) = (n_xi, n_fn)
    finite = grid[np.isfinite(grid)]
    if finite.size == 0:
        raise ValueError("values: no finite value to draw")
    if log:
        positive = finite[finite > 0]
        if positive.size == 0:
            raise ValueError("values: log=True needs positive values")
        vmin, vmax = float(positive.min()), float(positive.max())
        levels = np.geomspace(vmin, vmax if vmax > vmin else vmin * 10, 22)
        norm = mcolors.LogNorm(levels[0], levels[-1])
        grid = np.where(grid > 0, grid, np.nan)
    else:
        vmin, vmax = float(finite.min()), float(finite.max())
        if vmax == vmin:
            vmin, vmax = vmin - 0.5 * max(abs(vmin), 1.0), vmax + 0.5 * max(abs(vmax), 1.0)
        # Round level values, so the colour bar reads 0.2, 0.4, … rather than 0.127, 0.334, …
        levels = MaxNLocator(nbins=20).tick_values(vmin, vmax)
        norm = mcolors.Normalize(levels[0], levels[-1])
    filled = ax.contourf(fn, xi, grid, levels=levels, cmap=cmap, norm=norm)
    bar = fig.colorbar(filled, ax=ax, label=label)
    if log:
        bar.ax.yaxis.set_minor_formatter(NullFormatter())
    # Low values are dark in viridis/cividis, so white hatching shows on the region below.
    _hatch(ax, fn, xi, grid < threshold, "//", "white")
    if np.nanmin(grid) < threshold < np.nanmax(grid):
        ax.contour(fn, xi, grid, levels=[threshold], colors="white", linewidths=4.0)
        ax.contour(fn, xi, grid, levels=[threshold], colors="black", linewidths=2.2)
    bar.ax.axhline(threshold, color="black", lw=2.2)
    ax.set_xlabel(FN_LABEL)
    ax.set_ylabel(XI_LABEL)
    units = _units(label)
    return [
        Line2D([], [], color="black", lw=2.2, label=f"threshold {threshold:g} {units}".rstrip()),
        Patch(facecolor="0.35", edgecolor="white", hatch="//", label=region_label),
    ]


def plot_design_map(
    fn_hz,
    xi,
    values,
    *,
    threshold: float,
    label: str,
    title: str = "",
    cmap: str = "viridis",
    log: bool = False,
    region_label: str | None = None,
    highlight=None,
) -> Figure:
    """A metric over the design plane (f_ns on x, ξ_s on y) with its threshold contour.

    Args:
        fn_hz: natural frequencies ``(n_fn,)`` in Hz.
        xi: damping ratios ``(n_xi,)``.
        values: the metric ``(n_fn, n_xi)`` (NaN allowed: drawn blank).
        threshold: drawn as a bold contour; the region below it is hatched.
        label: colour-bar label with units, e.g. ``"RMS acceleration (m/s²)"``.
        title: scenario line.
        cmap: colour map name; ``log``: logarithmic colour scale.
        region_label: legend text of the hatched region (default ``"below <threshold>"``), e.g.
            ``"comfortable: < 0.315 m/s²"``.
        highlight: optional ``(label, f_ns_hz, xi)`` marked with a star.
    """
    fn, xi_arr, vals = _grid_inputs(fn_hz, xi, values, "values")
    threshold = float(threshold)
    fig = _figure(WIDE)
    ax = fig.subplots()
    handles = _draw_map(
        fig,
        ax,
        fn,
        xi_arr,
        vals,
        threshold=threshold,
        label=label,
        region_label=region_label or f"below {threshold:g}",
        cmap=cmap,
        log=log,
    )
    handles += _highlight_design(ax, highlight)
    fig.legend(
        handles=handles, loc="outside lower center", ncols=len(handles), fontsize=8.5, frameon=False
    )
    _heading(fig, f"Design map: {label}", title)
    return fig


def _highlight_design(ax: Axes, highlight) -> list:
    if highlight is None:
        return []
    name, f0, x0 = _unpack("highlight", highlight, 3)
    (star,) = ax.plot(
        [float(f0)],
        [float(x0)],
        marker="*",
        ms=15,
        color="#E69F00",
        mec="black",
        mew=1.0,
        ls="none",
        zorder=8,
        label=str(name),
    )
    return [star]


def plot_design_maps(
    fn_hz,
    xi,
    acc,
    fdyn,
    *,
    acc_limit: float = COMFORT_LIMIT,
    fdyn_limit: float = FDYN_LIMIT,
    title: str = "",
    highlight=None,
) -> Figure:
    """Comfort and safety maps side by side, with the region meeting both criteria outlined.

    Args:
        fn_hz: natural frequencies ``(n_fn,)`` in Hz.
        xi: damping ratios ``(n_xi,)``.
        acc: RMS sprung-mass acceleration ``(n_fn, n_xi)`` in m/s².
        fdyn: RMS dynamic tyre force ``(n_fn, n_xi)`` in N.
        acc_limit: comfort limit, m/s² (0.315, ISO 2631); fdyn_limit: safety limit, N (625,
            eq. 19).
        title: scenario line.
        highlight: optional ``(label, f_ns_hz, xi)`` marked with a star on both maps.

    A colour scale is logarithmic when its values span more than two decades.
    """
    fn, xi_arr, acc = _grid_inputs(fn_hz, xi, acc, "acc")
    fdyn = _same_shape("fdyn", fdyn, acc.shape, "acc")
    fig = _figure((12.0, 5.0))
    ax_acc, ax_f = fig.subplots(1, 2)
    # max of the two ratios to their limits is < 1 exactly where both criteria hold, and its
    # contour at 1 follows the two threshold contours smoothly (a boolean mask would not).
    with np.errstate(invalid="ignore"):
        worst = np.maximum(acc / acc_limit, fdyn / fdyn_limit).T
    any_both = bool(np.nanmin(worst) < 1.0) if np.isfinite(worst).any() else False
    panels = (
        (
            ax_acc,
            acc,
            acc_limit,
            "RMS sprung-mass acceleration (m/s²)",
            "viridis",
            f"comfortable: < {acc_limit:g} m/s²",
        ),
        (
            ax_f,
            fdyn,
            fdyn_limit,
            "RMS dynamic tyre force F_dyn (N)",
            "cividis",
            f"safe: < {fdyn_limit:g} N (R ≥ 0.75)",
        ),
    )
    for ax, vals, limit, label, cmap, region in panels:
        span = _positive_range(vals)
        log = span is not None and span[1] > 100 * span[0]
        handles = _draw_map(
            fig,
            ax,
            fn,
            xi_arr,
            vals,
            threshold=limit,
            label=label,
            region_label=region,
            cmap=cmap,
            log=log,
        )
        if any_both:
            if np.nanmax(worst) > 1.0:
                ax.contour(
                    fn,
                    xi_arr,
                    worst,
                    levels=[1.0],
                    colors=FEASIBLE_COLOR,
                    linewidths=3.0,
                    linestyles="--",
                )
            handles.append(
                Line2D(
                    [],
                    [],
                    color=FEASIBLE_COLOR,
                    lw=3.0,
                    ls="--",
                    label="edge of comfortable and safe",
                )
            )
        else:
            handles.append(Line2D([], [], color="none", label="no design is comfortable and safe"))
        handles += _highlight_design(ax, highlight)
        ax.set_title(label.split(" (")[0], fontsize=10)
        ax.legend(
            handles=handles,
            loc="upper center",
            bbox_to_anchor=(0.5, -0.13),
            ncols=2,
            fontsize=8.5,
            frameon=False,
        )
    _heading(fig, "Design maps over (f_ns, ξ_s): comfort and safety", title)
    return fig


# --------------------------------------------------------------------------------------------
# Pareto fronts and optimizer history (§3.2)
# --------------------------------------------------------------------------------------------


def _front(name: str, item) -> tuple[str, np.ndarray, np.ndarray]:
    label, acc, fdyn = _unpack(name, item, 3)
    acc = np.atleast_1d(np.asarray(acc, dtype=np.float64))
    if acc.ndim != 1 or acc.size == 0:
        raise ValueError(f"{name} acc: expected a non-empty 1-D array, got shape {acc.shape}")
    fdyn = _same_shape(
        f"{name} fdyn", np.atleast_1d(np.asarray(fdyn, dtype=np.float64)), acc.shape, "acc"
    )
    order = np.argsort(acc)
    return str(label), acc[order], fdyn[order]


def plot_pareto(
    fronts,
    *,
    reference=None,
    highlight=None,
    title: str = "",
    acc_limit: float = COMFORT_LIMIT,
    fdyn_limit: float = FDYN_LIMIT,
) -> Figure:
    """Pareto fronts of comfort against safety (paper Fig. 8).

    Args:
        fronts: list of ``(label, acc, fdyn)``: RMS accelerations ``(k,)`` in m/s² and RMS
            dynamic tyre forces ``(k,)`` in N; drawn as markers joined in order of acc.
        reference: optional ``(label, acc, fdyn)`` drawn as a thin grey line (for example the
            front of a dense grid sweep).
        highlight: optional ``(label, acc, fdyn)`` of one recommended design (scalars), drawn as
            a star and annotated.
        title: scenario line.
        acc_limit, fdyn_limit: the thresholds (0.315 m/s², 625 N); the quadrant meeting both is
            shaded.
    """
    fronts = [_front(f"fronts[{i}]", item) for i, item in enumerate(_nonempty("fronts", fronts))]
    ref = _front("reference", reference) if reference is not None else None
    star = None
    if highlight is not None:
        name, a0, f0 = _unpack("highlight", highlight, 3)
        if np.ndim(a0) != 0 or np.ndim(f0) != 0:
            raise ValueError("highlight: acc and fdyn must be scalars (one design)")
        star = (str(name), float(a0), float(f0))
    fig = _figure(WIDE)
    ax = fig.subplots()
    if ref is not None:
        ax.plot(ref[1], ref[2], color="0.5", lw=1.0, zorder=2, label=ref[0])
    markers = "osD^vP"
    for i, (label, acc, fdyn) in enumerate(fronts):
        ax.plot(
            acc,
            fdyn,
            color=_color(i),
            marker=markers[i % len(markers)],
            ms=5,
            lw=1.0,
            mec="white",
            mew=0.5,
            zorder=3,
            label=f"{label} ({acc.size} designs)",
        )
    if star is not None:
        ax.plot(
            [star[1]],
            [star[2]],
            marker="*",
            ms=17,
            color="#E69F00",
            mec="black",
            mew=1.0,
            ls="none",
            zorder=6,
            label=star[0],
        )
        ax.annotate(
            f"{star[0]}\n{star[1]:.3g} m/s², {star[2]:.0f} N",
            (star[1], star[2]),
            xytext=(28, 28),
            textcoords="offset points",
            fontsize=8.5,
            zorder=7,
            arrowprops={"arrowstyle": "->", "color": "0.2", "lw": 0.9},
            bbox={"boxstyle": "round,pad=0.3", "fc": "white", "ec": "0.6", "alpha": 0.95},
        )
    # Keep both thresholds in view so the distance to them can be read.
    ax.update_datalim([(acc_limit, fdyn_limit)])
    ax.autoscale_view()
    xlo, xhi = ax.get_xlim()
    ylo, yhi = ax.get_ylim()
    xlo, ylo = max(xlo, 0.0), max(ylo, 0.0)
    xhi, yhi = max(xhi, acc_limit * 1.06), max(yhi, fdyn_limit * 1.06)
    ax.add_patch(
        Rectangle(
            (xlo, ylo),
            acc_limit - xlo,
            fdyn_limit - ylo,
            color=FEASIBLE_COLOR,
            alpha=0.08,
            lw=0,
            zorder=0,
        )
    )
    _threshold_line(
        ax, acc_limit, f"comfort limit {acc_limit:g} m/s²", horizontal=False, side="top"
    )
    _threshold_line(ax, fdyn_limit, f"safety limit {fdyn_limit:g} N (R = 0.75)", side="left")
    ax.set_xlim(xlo, xhi)
    ax.set_ylim(ylo, yhi)
    ax.text(
        0.01,
        0.01,
        "comfortable and safe",
        transform=ax.transAxes,
        fontsize=8.5,
        color=FEASIBLE_COLOR,
        ha="left",
        va="bottom",
        fontweight="bold",
    )
    ax.set_xlabel(ACC_LABEL)
    ax.set_ylabel("RMS dynamic tyre force (N)")
    ax.grid(alpha=0.3)
    # Below the axes: inside, any corner may hold a front, a threshold or its label.
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.14), ncols=2, fontsize=8.5, frameon=False)
    _heading(fig, "Pareto front: comfort vs safety (paper Fig. 8)", title)
    return fig


def plot_history(
    generations,
    hypervolume,
    n_fronts=None,
    *,
    title: str = "",
    hypervolume_label: str = "hypervolume (m/s²·N)",
    fronts_label: str = "number of non-dominated fronts",
) -> Figure:
    """NSGA-II convergence: hypervolume against generation, front count on a twin axis.

    Args:
        generations: generation numbers ``(g,)``.
        hypervolume: hypervolume of the first front ``(g,)`` (objective units, m/s²·N unless
            normalized; relabel with ``hypervolume_label``).
        n_fronts: optional ``(g,)`` count (fronts, or designs on the first front; relabel with
            ``fronts_label``).
        title: scenario line.
    """
    gen = _vector("generations", generations)
    hv = _same_shape("hypervolume", hypervolume, gen.shape, "generations")
    fig = _figure(WIDE)
    ax = fig.subplots()
    c_hv, c_n = _color(0), _color(1)
    final = hv[np.isfinite(hv)]
    hv_name = f"hypervolume (final {final[-1]:.4g})" if final.size else "hypervolume"
    ax.plot(
        gen, hv, color=c_hv, lw=1.8, marker="o" if gen.size <= 60 else None, ms=3.5, label=hv_name
    )
    ax.set_xlabel("generation")
    ax.set_ylabel(hypervolume_label, color=c_hv)
    ax.tick_params(axis="y", colors=c_hv)
    ax.grid(alpha=0.3)
    ax.set_xlim(gen.min(), gen.max())
    handles = list(ax.get_lines())
    if n_fronts is not None:
        count = _same_shape("n_fronts", n_fronts, gen.shape, "generations")
        twin = ax.twinx()
        twin.step(gen, count, where="mid", color=c_n, lw=1.3, ls="--", label=fronts_label)
        twin.set_ylabel(fronts_label, color=c_n)
        twin.tick_params(axis="y", colors=c_n)
        twin.set_ylim(bottom=0)
        twin.yaxis.set_major_locator(MaxNLocator(integer=True))
        handles += list(twin.get_lines())
    fig.legend(handles=handles, loc="outside lower center", ncols=2, fontsize=8.5)
    _heading(fig, "NSGA-II convergence", title)
    return fig


# --------------------------------------------------------------------------------------------
# Benchmarks
# --------------------------------------------------------------------------------------------


def plot_scaling(
    x, series, *, xlabel: str, ylabel: str, title: str = "", loglog: bool = True
) -> Figure:
    """Benchmark curves, with a dashed linear-scaling reference through the first point.

    Args:
        x: sizes ``(k,)`` (for example batch size).
        series: list of ``(label, y)``, each ``(k,)`` (NaN for missing points).
        xlabel, ylabel: axis labels with units, e.g. ``"batch size (simulations)"``,
            ``"wall time (s)"``.
        title: scenario line (device, precision, …).
        loglog: logarithmic axes (default) or linear.
    """
    x = _vector("x", x)
    series = _nonempty("series", series)
    rows = []
    for i, item in enumerate(series):
        label, y = _unpack(f"series[{i}]", item, 2)
        rows.append((str(label), _same_shape(f"series[{i}] y", y, x.shape, "x")))
    fig = _figure(WIDE)
    ax = fig.subplots()
    markers = "osD^vP"
    for i, (label, y) in enumerate(rows):
        ax.plot(x, y, color=_color(i), marker=markers[i % len(markers)], ms=5, lw=1.5, label=label)
    y0 = rows[0][1]
    first = np.flatnonzero(np.isfinite(y0) & (y0 > 0 if loglog else np.isfinite(y0)))
    if first.size:
        j = first[0]
        ref = y0[j] * x / x[j]
        ax.plot(x, ref, color="0.35", lw=1.1, ls="--", zorder=1, label="linear (∝ x)")
    if loglog:
        ax.set_xscale("log")
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(which="major", alpha=0.35)
    if loglog:
        ax.grid(which="minor", alpha=0.1)
    ax.legend(loc="upper left", fontsize=8.5, framealpha=0.95)
    _heading(fig, "Benchmark scaling", title)
    return fig
