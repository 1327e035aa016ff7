"""Pareto fronts (paper Fig. 8), NSGA-II convergence, benchmark scaling."""

from __future__ import annotations


import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle
from matplotlib.ticker import MaxNLocator

from qcm_jax.criteria import COMFORT_LIMIT

from qcm_jax.plots._base import (
    _star,
    FDYN_LIMIT,
    FEASIBLE_COLOR,
    WIDE,
    ACC_LABEL,
    _color,
    _figure,
    _heading,
    _vector,
    _same_shape,
    _nonempty,
    _unpack,
    _threshold_line,
)

__all__ = ['plot_pareto', 'plot_history', 'plot_scaling']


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
        acc_limit, fdyn_limit: the thresholds (0.315 m/s²; the scenario's safety limit in N,
            25 % of its F_stat, 625 N for the paper's vehicle); the quadrant meeting both is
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
        _star(ax, star[1], star[2], star[0], ms=17, zorder=6)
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
