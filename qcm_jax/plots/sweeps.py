"""Sweeps over the design space: metric vs f_ns (paper Figs. 6–7) and design maps."""

from __future__ import annotations

import re

import numpy as np
from matplotlib import colors as mcolors
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from matplotlib.ticker import MaxNLocator, NullFormatter

from qcm_jax.criteria import COMFORT_BOUNDS, COMFORT_LIMIT

from qcm_jax.plots._base import (
    _star,
    FDYN_LIMIT,
    FEASIBLE_COLOR,
    WIDE,
    ACC_LABEL,
    FDYN_LABEL,
    FN_LABEL,
    XI_LABEL,
    _figure,
    _heading,
    _vector,
    _same_shape,
    _unpack,
    _positive_range,
    _threshold_line,
    _quiet_side,
    _outside_legend,
)

__all__ = ['plot_metric_vs_fn', 'plot_design_map', 'plot_design_maps', 'sweep_figures']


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
    fdyn_limit: float = FDYN_LIMIT,
) -> Figure:
    """RMS acceleration (paper Fig. 6) or dynamic tyre force (Fig. 7) against f_ns, per ξ_s.

    Args:
        fn_hz: natural frequencies f_ns ``(n_fn,)`` in Hz.
        xi_values: damping ratios ξ_s ``(n_xi,)``.
        mean: the metric ``(n_xi, n_fn)``: m/s² for ``metric="acc"``, N for ``"fdyn"``.
        lo, hi: optional ``(n_xi, n_fn)`` lower and upper edges of a Monte Carlo band (for
            example the 5 % and 95 % quantiles over road seeds), both or neither.
        metric: ``"acc"`` or ``"fdyn"``; picks the axis label and the default threshold
            (0.315 m/s², ISO 2631; ``fdyn_limit``, eq. 19).
        threshold, threshold_label: override the threshold value and its text.
        band_label: legend text of the band.
        fdyn_limit: the scenario's safety limit in N, 25 % of its F_stat
            (:func:`qcm_jax.criteria.safety_limit`; 625 N for the paper's vehicle).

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
        ylabel, default = FDYN_LABEL, float(fdyn_limit)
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
    return [_star(ax, float(f0), float(x0), str(name), ms=15, zorder=8)]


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
        acc_limit: comfort limit, m/s² (0.315, ISO 2631); fdyn_limit: the scenario's safety
            limit, N (25 % of F_stat, eq. 19; 625 for the paper's vehicle).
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


def sweep_figures(result, *, road_length: float, fdyn_limit: float, maps: bool = True):
    """The figures of a sweep, one (speed, K) cell at a time, as the sweep command names them.

    Per cell: Figs. 6–7 (``fig6_acc_vs_fn``, ``fig7_fdyn_vs_fn``: the seed mean against f_ns
    per ξ_s, with the 5–95 % band over several seeds) when the grid has at most 8 ξ_s values
    and at least 2 f_ns, and the design maps (``design_maps``: seed means) on grids of at
    least 5 × 5 when ``maps``. A sweep of several cells adds ``_v{speed}_k{K}`` to each name.

    Args:
        result: a :class:`~qcm_jax.sweep.SweepResult`.
        road_length: L in m (for the titles).
        fdyn_limit: the scenario's safety limit, N (25 % of F_stat).
        maps: draw the design maps.

    Yields:
        ``(file_name, Figure)``, one figure at a time (save it before asking for the next).
    """
    from qcm_jax.sweep import summarize  # the Monte Carlo statistics of a result

    speeds, ks = result.coords["speed"], result.coords["road_k"]
    fn, xi = result.coords["f_ns"], result.coords["xi"]
    n_seed = len(result.coords["seed"])
    band = n_seed > 1
    for i, v in enumerate(speeds):
        for j, k in enumerate(ks):
            suffix = "" if len(speeds) * len(ks) == 1 else f"_v{v:g}_k{k:g}"
            title = (f"K = {k:g}, v = {v:g} m/s, L = {road_length:g} m, "
                     f"{n_seed} road seed{'s' if n_seed > 1 else ''}")
            stats = {m: summarize(result.values[m][i, j], axis=0)
                     for m in ("acc_rms", "fdyn_rms")}
            if len(xi) <= 8 and len(fn) >= 2:
                for metric, name, fig_no in (("acc", "acc_rms", 6), ("fdyn", "fdyn_rms", 7)):
                    fig = plot_metric_vs_fn(
                        fn, xi, stats[name]["mean"].T,
                        lo=stats[name]["p05"].T if band else None,
                        hi=stats[name]["p95"].T if band else None,
                        metric=metric, title=title, fdyn_limit=fdyn_limit,
                    )
                    yield f"fig{fig_no}_{metric}_vs_fn{suffix}.png", fig
            if maps and len(fn) >= 5 and len(xi) >= 5:
                fig = plot_design_maps(fn, xi, stats["acc_rms"]["mean"],
                                       stats["fdyn_rms"]["mean"], fdyn_limit=fdyn_limit,
                                       title=f"design space (seed mean): {title}")
                yield f"design_maps{suffix}.png", fig
