"""Fronts of any two or three objectives: a scatter, or the pairwise projections of three."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from qcm_jax.plots._base import _color, _figure, _heading

__all__ = ["METRIC_LABELS", "plot_objectives"]

METRIC_LABELS = {
    "acc_rms": "RMS sprung-mass acceleration (m/s²)",
    "fdyn_rms": "RMS dynamic tyre force F_dyn (N)",
    "travel_rms": "RMS suspension travel (m)",
    "fdyn_max": "peak dynamic tyre force |F_dyn| (N)",
    "travel_max": "peak suspension travel |z_s − z_p| (m)",
    "liftoff_fraction": "fraction of time with the wheel off the road",
}


def plot_objectives(f, names, *, reference=None, highlight=None, title: str = "") -> Figure:
    """A front of two objectives, or the three pairwise projections of three.

    Args:
        f: ``(n, m)`` objective values (m = 2 or 3), in the units of ``names``.
        names: the m metric names (keys of :data:`METRIC_LABELS`, or any label).
        reference: optional ``(label, (k, m) array)``, e.g. a dense grid's non-dominated set,
            drawn in grey behind the front.
        highlight: optional ``(label, (m,) array)``, e.g. the recommended design.
        title: the scenario line.

    With three objectives each panel plots two of them and colours the points by the third
    (viridis, its colour bar labelled), so the whole front is readable on paper.
    """
    f = np.asarray(f, np.float64)
    if f.ndim != 2 or f.shape[1] not in (2, 3) or len(names) != f.shape[1] or not len(f):
        raise ValueError(f"f: expected a non-empty (n, 2) or (n, 3) array matching names, got "
                         f"shape {f.shape} and {len(names)} names")
    m = f.shape[1]
    labels = [METRIC_LABELS.get(n, n) for n in names]
    pairs = [(0, 1)] if m == 2 else [(0, 1), (0, 2), (1, 2)]
    fig = _figure((6.4, 4.8) if m == 2 else (15.0, 4.6))
    axes = fig.subplots(1, len(pairs), squeeze=False)[0]
    for ax, (i, j) in zip(axes, pairs):
        if reference is not None:
            ref_label, ref = reference
            ref = np.asarray(ref, np.float64)
            ax.scatter(ref[:, i], ref[:, j], s=4, color="0.75", label=ref_label, zorder=1)
        if m == 2:
            order = np.argsort(f[:, i])
            ax.plot(f[order, i], f[order, j], "o-", ms=4, color=_color(0), label="front",
                    zorder=2)
        else:
            k = 3 - i - j
            points = ax.scatter(f[:, i], f[:, j], c=f[:, k], s=14, cmap="viridis",
                                label="front", zorder=2)
            fig.colorbar(points, ax=ax, label=labels[k])
        if highlight is not None:
            h_label, h = highlight
            ax.scatter([h[i]], [h[j]], marker="*", s=180, color=_color(5), edgecolor="k",
                       label=h_label, zorder=3)
        ax.set_xlabel(labels[i])
        ax.set_ylabel(labels[j])
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    heading = "Pareto front" if m == 2 else "Pareto front of three objectives (projections)"
    _heading(fig, heading, title)
    return fig
