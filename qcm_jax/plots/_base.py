"""Shared constants and helpers of the figures (not public)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from matplotlib import patheffects
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import FuncFormatter

from qcm_jax.types import ISO_CLASSES



# N: eq. 19, 25 % of the paper's F_stat = 250 kg · 10 m/s². Only a default: figures of any
# other vehicle are given its own limit (criteria.safety_limit of its static load).
FDYN_LIMIT = 625.0
ISO8608_N0 = 0.1  # cycles/m, reference spatial frequency of ISO 8608
# Upper limits of ISO 8608 classes A … G: G_d(n0) = 32e-6 · 4^j m³, j = 0 … 6.
ISO8608_BOUNDS = tuple(32e-6 * 4.0**j for j in range(7))
ISO8608_CLASSES = ISO_CLASSES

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


def _star(ax: Axes, x: float, y: float, label: str, *, ms: float, zorder: float):
    """The recommended-design marker shared by maps and fronts."""
    (star,) = ax.plot([x], [y], marker="*", ms=ms, color="#E69F00", mec="black", mew=1.0,
                      ls="none", zorder=zorder, label=label)
    return star
