"""One design in detail: wheel load over time (paper Fig. 1) and frequency responses."""

from __future__ import annotations


import numpy as np
from matplotlib import patheffects
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from qcm_jax.criteria import SAFE_MARGIN

from qcm_jax.plots._base import (
    THRESHOLD_COLOR,
    _color,
    _figure,
    _heading,
    _vector,
    _same_shape,
    _nonempty,
    _unpack,
    _plain_log_ticks,
    _outside_legend,
)

__all__ = ['design_label', 'plot_wheel_load', 'plot_frequency_response', 'plot_design_responses']


def design_label(fn_hz: float, xi: float, k_s: float | None = None,
                 b_s: float | None = None) -> str:
    """One design as the figures name it, ``"f_ns = 1.2 Hz, ξ_s = 0.25"``, followed by
    ``" (k_s = … N/m, b_s = … N·s/m)"`` when ``k_s`` and ``b_s`` are given."""
    text = f"f_ns = {fn_hz:.3g} Hz, ξ_s = {xi:.3g}"
    if k_s is not None and b_s is not None:
        text += f" (k_s = {k_s:.0f} N/m, b_s = {b_s:.0f} N·s/m)"
    return text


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


def plot_design_responses(responses, fn_hz, xi, *, weighted: bool = False) -> Figure:
    """:func:`plot_frequency_response` of designs, each labelled by its f_ns and ξ_s.

    Args:
        responses: :func:`qcm_jax.spectral.frequency_responses`' result (``frequency_hz``,
            ``acc`` and ``fdyn`` ``(n_designs, n_freq)``, ``modes_hz`` ``(n_designs, 2)``).
        fn_hz, xi: ``(n_designs,)`` the designs' f_ns (Hz) and ξ_s, for the labels.
        weighted: the acceleration is W_k-weighted (said in the title).
    """
    labels = [design_label(f, x) for f, x in zip(fn_hz, xi)]
    curves = [(label, acc, fdyn) for label, acc, fdyn in zip(labels, responses.acc,
                                                             responses.fdyn)]
    modes = [(label, float(bounce), float(hop))
             for label, (bounce, hop) in zip(labels, responses.modes_hz)]
    title = "z̈_s W_k-weighted (ISO 2631-1)" if weighted else ""  # the heading says the rest
    return plot_frequency_response(responses.frequency_hz, curves, modes=modes, title=title)
