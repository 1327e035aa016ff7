"""Figures: each one renders to a real PNG, carries units and the paper's thresholds, and
rejects mis-shaped input by naming the argument.

The checks read the artists back (lines, texts, legends, contour levels) and compare them with
values computed here from the inputs, not with anything the plotting code returned earlier.
"""

from __future__ import annotations

import ast
import io
import subprocess
import sys
import threading
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from matplotlib.contour import ContourSet
from matplotlib.figure import Figure

from qcm_jax import plots
from qcm_jax.files import save_figure

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


# --------------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------------


def _saved_png(fig: Figure, tmp_path, name: str) -> bytes:
    path = save_figure(fig, tmp_path / f"{name}.png", dpi=150)
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC
    assert len(data) > 10_000, f"{name}.png is only {len(data)} bytes"
    return data


def _main_axes(fig: Figure):
    # Colour bars are Axes too; they carry the label "<colorbar>".
    return [ax for ax in fig.axes if ax.get_label() != "<colorbar>"]


def _hline_at(ax, y: float) -> bool:
    for line in ax.get_lines():
        ydata = np.asarray(line.get_ydata(), dtype=float)
        if ydata.size == 2 and np.allclose(ydata, y, rtol=1e-12, atol=0):
            return True
    return False


def _vline_at(ax, x: float) -> bool:
    for line in ax.get_lines():
        xdata = np.asarray(line.get_xdata(), dtype=float)
        if xdata.size == 2 and np.allclose(xdata, x, rtol=1e-12, atol=0):
            return True
    return False


def _legend_texts(fig: Figure) -> list[str]:
    legends = list(fig.legends) + [ax.get_legend() for ax in fig.axes if ax.get_legend()]
    return [t.get_text() for leg in legends for t in leg.get_texts()]


def _all_texts(fig: Figure) -> str:
    parts = [t.get_text() for ax in fig.axes for t in ax.texts]
    parts += _legend_texts(fig)
    parts += [fig.get_suptitle()]
    return "\n".join(parts)


def _contour_levels(ax) -> list[tuple[float, ...]]:
    return [tuple(c.levels) for c in ax.collections if isinstance(c, ContourSet)]


# --------------------------------------------------------------------------------------------
# Roads
# --------------------------------------------------------------------------------------------


def _roads():
    x = np.linspace(0.0, 250.0, 1001)
    return [(f"K = {k}", x, 2.0**k * 1e-3 * np.sin(2 * np.pi * x / (20.0 + k))) for k in (2, 3, 4)]


def test_plot_roads(tmp_path):
    profiles = _roads()
    fig = plots.plot_roads(profiles, title="L = 250 m")
    _saved_png(fig, tmp_path, "roads")
    axes = _main_axes(fig)
    assert len(axes) == 3
    assert "(m)" in axes[-1].get_xlabel()
    assert all("(mm)" in ax.get_ylabel() for ax in axes)
    # One height scale for every class, in millimetres, covering the roughest road.
    assert len({ax.get_ylim() for ax in axes}) == 1
    peak_mm = max(np.abs(h).max() for _, _, h in profiles) * 1e3
    assert axes[0].get_ylim()[1] >= peak_mm and axes[0].get_ylim()[0] <= -peak_mm
    for ax, (_, _, h) in zip(axes, profiles):
        np.testing.assert_allclose(ax.get_lines()[0].get_ydata(), h * 1e3)
    assert "L = 250 m" in fig.get_suptitle()


def test_plot_road_sets_draw_each_sets_first_road_and_periodogram():
    x = np.linspace(0.0, 100.0, 11)
    n = np.array([0.01, 0.1, 1.0])
    sets = [SimpleNamespace(label=f"K = {k}", seeds=np.array(seeds), x=x,
                            heights=np.stack([(k + s) * 1e-3 * np.ones_like(x) for s in seeds]),
                            psd_n=n, psd=k * 1e-6 / n**2, model_gd_n0=k * 1e-6,
                            model_waviness=w, measured=False)
            for k, seeds, w in ((2, [7], 2.0), (3, [7, 8], 2.5))]
    profiles = plots.plot_road_sets(sets, title="t")
    texts = _all_texts(profiles)
    assert "K = 2" in texts and "K = 3, seed 7" in texts
    for ax, mm in zip(_main_axes(profiles), (9.0, 10.0)):  # the first seed's road, in mm
        np.testing.assert_allclose(ax.get_lines()[0].get_ydata(), mm)
    psd = plots.plot_road_set_psds(sets, title="t")
    (ax,) = _main_axes(psd)
    drawn = [np.asarray(line.get_ydata()) for line in ax.get_lines()]
    for k in (2, 3):  # each set's periodogram, as given
        assert any(y.shape == n.shape and np.allclose(y, k * 1e-6 / n**2) for y in drawn)
    # Each model line has its set's waviness: G_d(n0)·(n0/n)^w (w = 2.5 for the second).
    dashed = [ln for ln in ax.get_lines() if ln.get_linestyle() == "--"]
    for line, (g, w) in zip(dashed, ((2e-6, 2.0), (3e-6, 2.5))):
        xs = np.asarray(line.get_xdata())
        np.testing.assert_allclose(line.get_ydata(), g * (0.1 / xs) ** w, rtol=1e-12)
    assert "eq. 15" in profiles.get_suptitle()
    measured = [sets[0]._replace(measured=True) if hasattr(sets[0], "_replace") else
                SimpleNamespace(**{**vars(sets[0]), "measured": True})]
    heading = plots.plot_road_sets(measured, title="t").get_suptitle()
    assert "measured" in heading and "eq. 15" not in heading


def test_plot_roads_bad_shape():
    x = np.linspace(0, 1, 10)
    with pytest.raises(ValueError, match=r"profiles\[1\] h_m"):
        plots.plot_roads([("a", x, x), ("b", x, x[:-1])])
    with pytest.raises(ValueError, match="profiles"):
        plots.plot_roads([])


# --------------------------------------------------------------------------------------------
# Road PSD
# --------------------------------------------------------------------------------------------


def test_plot_road_psd(tmp_path):
    n = np.linspace(0.0, 4.0, 1001)  # includes n = 0, which a log axis must skip
    rng = np.random.default_rng(1)
    gd0 = {2: 8e-6, 3: 32e-6}
    entries = []
    for k, g in gd0.items():
        model = g * (0.1 / np.where(n > 0, n, 1.0)) ** 2
        entries.append((f"K = {k}", n, model * rng.exponential(size=n.size), g))
    fig = plots.plot_road_psd(entries)
    _saved_png(fig, tmp_path, "road_psd")
    (ax,) = _main_axes(fig)
    assert ax.get_xscale() == ax.get_yscale() == "log"
    assert "cycles/m" in ax.get_xlabel() and "m³" in ax.get_ylabel()
    # Each model line is G_d(n0)·(n0/n)², dashed; the seven class limits 32e-6·4^j are drawn.
    dashed = [ln for ln in ax.get_lines() if ln.get_linestyle() == "--"]
    assert len(dashed) == 2
    for line, g in zip(dashed, gd0.values()):
        xs = np.asarray(line.get_xdata())
        np.testing.assert_allclose(line.get_ydata(), g * (0.1 / xs) ** 2, rtol=1e-12)
    limits = {
        round(float(ln.get_ydata()[0] * (ln.get_xdata()[0] / 0.1) ** 2), 12)
        for ln in ax.get_lines()
        if ln.get_linestyle() == "-" and len(ln.get_xdata()) == 64
    }
    assert limits == {round(32e-6 * 4.0**j, 12) for j in range(7)}
    letters = {t.get_text() for t in ax.texts}
    assert {"A", "B", "C"} <= letters


def test_plot_road_psd_bad_shape():
    n = np.linspace(0.01, 1, 10)
    with pytest.raises(ValueError, match=r"entries\[0\] psd_m3"):
        plots.plot_road_psd([("a", n, n[:5], 1e-6)])
    with pytest.raises(ValueError, match="gd_n0_m3"):
        plots.plot_road_psd([("a", n, n, -1.0)])


# --------------------------------------------------------------------------------------------
# Wheel load
# --------------------------------------------------------------------------------------------


def test_plot_wheel_load(tmp_path):
    t = np.linspace(0.0, 8.0, 2001)
    fdyn = 300.0 * np.sin(2 * np.pi * 1.2 * t) + 100.0 * np.cos(2 * np.pi * 11.0 * t)
    f_stat = 2500.0
    fig = plots.plot_wheel_load(t, fdyn, f_stat, title="K = 2, v = 30 m/s")
    _saved_png(fig, tmp_path, "wheel_load")
    top, bottom = _main_axes(fig)
    assert "(N)" in top.get_ylabel() and "(s)" in bottom.get_xlabel()
    rms = np.sqrt(np.mean(fdyn**2))
    np.testing.assert_allclose(top.get_lines()[0].get_ydata(), f_stat + fdyn)
    assert _hline_at(top, f_stat)
    assert _hline_at(top, f_stat + rms) and _hline_at(top, f_stat - rms)
    assert _hline_at(bottom, 625.0) and _hline_at(bottom, -625.0)  # 25 % of F_stat
    texts = _all_texts(fig)
    assert f"± {rms:.0f} N" in texts
    assert "lift-off" not in texts and not _hline_at(top, 0.0)


def test_plot_wheel_load_lift_off():
    t = np.linspace(0.0, 2.0, 501)
    fdyn = 2200.0 * np.sin(2 * np.pi * 2.0 * t)  # load dips to 300 N, under 20 % of 2500 N
    fig = plots.plot_wheel_load(t, fdyn, 2500.0)
    top = _main_axes(fig)[0]
    assert _hline_at(top, 0.0)
    assert "lift-off" in _all_texts(fig)
    assert "unsafe" in fig.get_suptitle()


def test_plot_wheel_load_bad_input():
    t = np.linspace(0, 1, 10)
    with pytest.raises(ValueError, match="fdyn_n"):
        plots.plot_wheel_load(t, np.zeros(9), 2500.0)
    with pytest.raises(ValueError, match="f_static_n"):
        plots.plot_wheel_load(t, np.zeros(10), 0.0)


# --------------------------------------------------------------------------------------------
# Frequency response
# --------------------------------------------------------------------------------------------


def test_plot_frequency_response(tmp_path):
    f = np.geomspace(0.1, 50.0, 400)
    w = 2j * np.pi * f
    h_acc = w**2 / (1 + w / 6.0 + (w / 6.0) ** 2)  # complex on purpose
    h_fdyn = 2e5 * w / (1 + w)
    fig = plots.plot_frequency_response(
        f,
        [("design a", h_acc, h_fdyn), ("design b", 2 * np.abs(h_acc), np.abs(h_fdyn))],
        modes=[("a", 1.0, 11.0), ("b", 1.5, 11.5)],
        title="m_s = 250 kg",
    )
    _saved_png(fig, tmp_path, "frequency_response")
    ax_acc, ax_f = _main_axes(fig)
    assert "(m/s²)/m" in ax_acc.get_ylabel() and "N/m" in ax_f.get_ylabel()
    assert "Hz" in ax_f.get_xlabel()
    assert ax_acc.get_xscale() == ax_acc.get_yscale() == "log"
    np.testing.assert_allclose(ax_acc.get_lines()[0].get_ydata(), np.abs(h_acc))
    for fm in (1.0, 11.0, 1.5, 11.5):
        assert _vline_at(ax_acc, fm) and _vline_at(ax_f, fm)
    assert any("4–8 Hz" in s and "stomach" in s for s in _legend_texts(fig))


def test_plot_design_responses_labels_each_design():
    f = np.geomspace(0.1, 50.0, 50)
    acc = np.stack([f, 2 * f])
    responses = SimpleNamespace(frequency_hz=f, acc=acc, fdyn=3 * acc,
                                modes_hz=np.array([[1.0, 11.0], [1.5, 11.5]]))
    fig = plots.plot_design_responses(responses, [1.2, 2.0], [0.25, 0.4], weighted=True)
    ax_acc, ax_f = _main_axes(fig)
    legend = _legend_texts(fig)
    assert "f_ns = 1.2 Hz, ξ_s = 0.25" in legend and "f_ns = 2 Hz, ξ_s = 0.4" in legend
    np.testing.assert_array_equal(ax_f.get_lines()[1].get_ydata(), 6 * f)
    assert _vline_at(ax_acc, 11.5) and "W_k-weighted" in _all_texts(fig)
    assert "W_k" not in _all_texts(plots.plot_design_responses(responses, [1, 2], [0.2, 0.4]))
    assert plots.design_label(1.0, 0.2, 9869.6, 628.3) == (
        "f_ns = 1 Hz, ξ_s = 0.2 (k_s = 9870 N/m, b_s = 628 N·s/m)")


def test_plot_frequency_response_bad_shape():
    f = np.geomspace(0.1, 50.0, 10)
    with pytest.raises(ValueError, match=r"responses\[0\] h_fdyn"):
        plots.plot_frequency_response(f, [("a", f, f[:3])])


# --------------------------------------------------------------------------------------------
# Metric against natural frequency
# --------------------------------------------------------------------------------------------


def _sweep():
    fn = np.linspace(0.5, 10.0, 40)
    xi = np.array([0.1, 0.3, 0.5, 0.7, 0.9])
    acc = 0.1 + 0.05 * fn[None, :] ** 1.5 * (1 + 0.3 * xi[:, None])
    return fn, xi, acc


def _sweep_result(n_speed=1, n_k=1, n_seed=3, fn=np.linspace(0.5, 3.0, 5),
                  xi=np.linspace(0.1, 0.9, 5)):
    shape = (n_speed, n_k, n_seed, fn.size, xi.size)
    rng = np.random.default_rng(0)
    values = {m: rng.uniform(0.2, 1.0, shape) * (1.0 if m == "acc_rms" else 1e3)
              for m in ("acc_rms", "fdyn_rms")}
    coords = {"speed": np.arange(1.0, n_speed + 1) * 10, "road_k": np.arange(2.0, 2 + n_k),
              "seed": np.arange(n_seed), "f_ns": fn, "xi": xi}
    return SimpleNamespace(coords=coords, values=values)


def test_sweep_figures_are_named_and_drawn_as_the_sweep_command_writes_them():
    result = _sweep_result()
    named = dict(plots.sweep_figures(result, road_length=50.0, fdyn_limit=1000.0))
    assert list(named) == ["fig6_acc_vs_fn.png", "fig7_fdyn_vs_fn.png", "design_maps.png"]
    (ax,) = _main_axes(named["fig6_acc_vs_fn.png"])
    acc = result.values["acc_rms"][0, 0]  # (seed, f_ns, ξ)
    for line, j in zip(ax.get_lines(), range(5)):  # one curve per ξ: the mean over the seeds
        np.testing.assert_allclose(line.get_ydata(), acc[:, :, j].mean(0), rtol=1e-12)
    assert len(ax.collections) == 5  # the 5–95 % bands
    assert "L = 50 m, 3 road seeds" in named["fig6_acc_vs_fn.png"].get_suptitle() + _all_texts(
        named["fig6_acc_vs_fn.png"])
    assert "threshold 1000 N" in _all_texts(named["design_maps.png"])

    cells = [name for name, _ in plots.sweep_figures(
        _sweep_result(n_speed=2, n_seed=1, xi=np.linspace(0.1, 0.9, 9)), road_length=50.0,
        fdyn_limit=625.0, maps=True)]
    assert cells == ["design_maps_v10_k2.png", "design_maps_v20_k2.png"]  # > 8 ξ: no curves
    one_seed = dict(plots.sweep_figures(_sweep_result(n_seed=1), road_length=50.0,
                                        fdyn_limit=625.0, maps=False))
    assert list(one_seed) == ["fig6_acc_vs_fn.png", "fig7_fdyn_vs_fn.png"]
    assert not _main_axes(one_seed["fig7_fdyn_vs_fn.png"])[0].collections  # no band


def test_plot_metric_vs_fn_acc_with_band(tmp_path):
    fn, xi, acc = _sweep()
    fig = plots.plot_metric_vs_fn(fn, xi, acc, lo=0.9 * acc, hi=1.1 * acc, metric="acc")
    _saved_png(fig, tmp_path, "acc_vs_fn")
    (ax,) = _main_axes(fig)
    assert "(m/s²)" in ax.get_ylabel() and "(Hz)" in ax.get_xlabel()
    assert _hline_at(ax, 0.315)
    legend = _legend_texts(fig)
    assert any("5–95 %" in s for s in legend)
    assert sum(s.startswith("ξ_s = ") for s in legend) == xi.size
    assert len(ax.collections) == xi.size  # one band per damping ratio
    for line, row in zip(ax.get_lines(), acc):
        np.testing.assert_allclose(line.get_ydata(), row)
    assert ax.get_yscale() == "linear"


def test_plot_metric_vs_fn_fdyn(tmp_path):
    fn, xi, _ = _sweep()
    fdyn = 150.0 + 40.0 * fn[None, :] + 0 * xi[:, None]  # < 2 decades: linear axis
    fig = plots.plot_metric_vs_fn(fn, xi, fdyn, metric="fdyn")
    _saved_png(fig, tmp_path, "fdyn_vs_fn")
    (ax,) = _main_axes(fig)
    assert "(N)" in ax.get_ylabel()
    assert _hline_at(ax, 625.0)
    assert ax.get_yscale() == "linear"
    assert len(ax.collections) == 0
    assert not any("5–95" in s for s in _legend_texts(fig))

    steep = 50.0 + 1e6 * np.exp(-6.0 * fn)[None, :] + 0 * xi[:, None]  # > 2 decades
    ax = _main_axes(plots.plot_metric_vs_fn(fn, xi, steep, metric="fdyn"))[0]
    assert ax.get_yscale() == "log"
    assert _hline_at(ax, 625.0)


def test_plot_metric_vs_fn_threshold_override():
    fn, xi, acc = _sweep()
    fig = plots.plot_metric_vs_fn(fn, xi, acc, threshold=0.5, threshold_label="my limit")
    ax = _main_axes(fig)[0]
    assert _hline_at(ax, 0.5) and not _hline_at(ax, 0.315)
    assert "my limit" in _all_texts(fig)


def test_plot_metric_vs_fn_bad_input():
    fn, xi, acc = _sweep()
    with pytest.raises(ValueError, match="mean"):
        plots.plot_metric_vs_fn(fn, xi, acc.T)
    with pytest.raises(ValueError, match="lo"):
        plots.plot_metric_vs_fn(fn, xi, acc, lo=acc[:, :-1], hi=acc)
    with pytest.raises(ValueError, match="hi"):
        plots.plot_metric_vs_fn(fn, xi, acc, lo=acc, hi=acc[1:])
    with pytest.raises(ValueError, match="lo, hi"):
        plots.plot_metric_vs_fn(fn, xi, acc, lo=acc)
    with pytest.raises(ValueError, match="metric"):
        plots.plot_metric_vs_fn(fn, xi, acc, metric="jerk")


# --------------------------------------------------------------------------------------------
# Design maps
# --------------------------------------------------------------------------------------------


def _maps():
    fn = np.linspace(0.5, 4.0, 30)
    xi = np.linspace(0.1, 0.9, 20)
    f, z = np.meshgrid(fn, xi, indexing="ij")  # (n_fn, n_xi)
    acc = 0.12 + 0.12 * f * (1 + 0.5 * z)
    fdyn = 200.0 + 250.0 * (f - 1.0) ** 2 / (0.3 + z)
    return fn, xi, acc, fdyn


def test_plot_design_map(tmp_path):
    fn, xi, acc, _ = _maps()
    fig = plots.plot_design_map(
        fn,
        xi,
        acc,
        threshold=0.315,
        label="RMS acceleration (m/s²)",
        region_label="comfortable: < 0.315 m/s²",
        highlight=("paper", 1.0, 0.2),
    )
    _saved_png(fig, tmp_path, "design_map")
    (ax,) = _main_axes(fig)
    assert "(Hz)" in ax.get_xlabel() and "ξ" in ax.get_ylabel()
    bars = [a for a in fig.axes if a.get_label() == "<colorbar>"]
    assert len(bars) == 1 and "(m/s²)" in bars[0].get_ylabel()
    assert (0.315,) in _contour_levels(ax)
    # The filled levels span the data (values shape (n_fn, n_xi) drawn with f_ns on x).
    filled = [c for c in ax.collections if isinstance(c, ContourSet) and c.filled]
    assert filled[0].levels.min() <= acc.min() and filled[0].levels.max() >= acc.max()
    assert ax.get_xlim() == (fn.min(), fn.max()) and ax.get_ylim() == (xi.min(), xi.max())
    legend = _legend_texts(fig)
    assert "comfortable: < 0.315 m/s²" in legend and "threshold 0.315 m/s²" in legend


def test_plot_design_map_log_and_bad_shape(tmp_path):
    fn, xi, _, fdyn = _maps()
    fig = plots.plot_design_map(fn, xi, fdyn * 1e3, threshold=625e3, label="F (N)", log=True)
    _saved_png(fig, tmp_path, "design_map_log")
    with pytest.raises(ValueError, match="values"):
        plots.plot_design_map(fn, xi, fdyn.T, threshold=625.0, label="F (N)")


def test_plot_design_maps(tmp_path):
    fn, xi, acc, fdyn = _maps()
    fig = plots.plot_design_maps(fn, xi, acc, fdyn, title="K = 2")
    _saved_png(fig, tmp_path, "design_maps")
    ax_acc, ax_f = _main_axes(fig)
    assert (0.315,) in _contour_levels(ax_acc)
    assert (625.0,) in _contour_levels(ax_f)
    both = (acc < 0.315) & (fdyn < 625.0)
    assert both.any() and not both.all()  # the fixture has a partial feasible region
    for ax in (ax_acc, ax_f):
        assert (1.0,) in _contour_levels(ax)  # edge of the region meeting both criteria
    assert "comfortable" in " ".join(_legend_texts(fig))
    bars = [a for a in fig.axes if a.get_label() == "<colorbar>"]
    assert "(m/s²)" in bars[0].get_ylabel() and "(N)" in bars[1].get_ylabel()


def test_plot_design_maps_no_feasible_design():
    fn, xi, acc, fdyn = _maps()
    fig = plots.plot_design_maps(fn, xi, acc + 1.0, fdyn)
    assert any("no design" in s for s in _legend_texts(fig))
    with pytest.raises(ValueError, match="fdyn"):
        plots.plot_design_maps(fn, xi, acc, fdyn[:, :-1])


# --------------------------------------------------------------------------------------------
# Pareto front, history, scaling
# --------------------------------------------------------------------------------------------


def test_plot_pareto(tmp_path):
    rng = np.random.default_rng(3)
    acc = rng.uniform(0.2, 0.4, 15)
    fdyn = 40.0 / acc + 50.0
    ref_acc = np.linspace(0.18, 0.45, 50)
    fig = plots.plot_pareto(
        [("NSGA-II", acc, fdyn)],
        reference=("grid front", ref_acc, 40.0 / ref_acc + 45.0),
        highlight=("recommended", 0.25, 210.0),
        title="K = 2, v = 30 m/s",
    )
    _saved_png(fig, tmp_path, "pareto")
    (ax,) = _main_axes(fig)
    assert "(m/s²)" in ax.get_xlabel() and "(N)" in ax.get_ylabel()
    assert _vline_at(ax, 0.315) and _hline_at(ax, 625.0)
    # Both thresholds are in view.
    assert ax.get_xlim()[1] > 0.315 and ax.get_ylim()[1] > 625.0
    front = next(ln for ln in ax.get_lines() if ln.get_label().startswith("NSGA-II"))
    order = np.argsort(acc)
    np.testing.assert_allclose(front.get_xdata(), acc[order])
    np.testing.assert_allclose(front.get_ydata(), fdyn[order])
    star = next(ln for ln in ax.get_lines() if ln.get_marker() == "*")
    assert (star.get_xdata()[0], star.get_ydata()[0]) == (0.25, 210.0)
    legend = _legend_texts(fig)
    assert "grid front" in legend and "recommended" in legend
    assert any("210 N" in t.get_text() for t in ax.texts)


def test_plot_pareto_bad_input():
    with pytest.raises(ValueError, match=r"fronts\[0\] fdyn"):
        plots.plot_pareto([("a", np.ones(3), np.ones(4))])
    with pytest.raises(ValueError, match="highlight"):
        plots.plot_pareto([("a", np.ones(3), np.ones(3))], highlight=("x", np.ones(2), 1.0))


def test_plot_history(tmp_path):
    gen = np.arange(30)
    hv = 1.0 - np.exp(-gen / 5.0)
    fig = plots.plot_history(gen, hv, n_fronts=np.maximum(1, 10 - gen // 3))
    _saved_png(fig, tmp_path, "history")
    assert len(fig.axes) == 2  # twin axis for the front count
    ax = fig.axes[0]
    assert "generation" in ax.get_xlabel() and "hypervolume" in ax.get_ylabel()
    np.testing.assert_allclose(ax.get_lines()[0].get_ydata(), hv)
    assert len(_legend_texts(fig)) == 2
    assert len(plots.plot_history(gen, hv).axes) == 1
    with pytest.raises(ValueError, match="n_fronts"):
        plots.plot_history(gen, hv, n_fronts=np.ones(3))


def test_plot_scaling(tmp_path):
    x = np.array([1.0, 10.0, 100.0, 1000.0])
    y = np.array([0.5, 0.6, 1.5, 9.0])
    fig = plots.plot_scaling(
        x, [("vmap", y), ("loop", 0.01 * x)], xlabel="batch size (sims)", ylabel="wall time (s)"
    )
    _saved_png(fig, tmp_path, "scaling")
    (ax,) = _main_axes(fig)
    assert ax.get_xscale() == ax.get_yscale() == "log"
    assert ax.get_xlabel() == "batch size (sims)" and ax.get_ylabel() == "wall time (s)"
    ref = next(ln for ln in ax.get_lines() if ln.get_linestyle() == "--")
    np.testing.assert_allclose(ref.get_ydata(), y[0] * x / x[0])  # slope 1 through the first point
    assert "linear" in ref.get_label()
    assert ax.get_xscale() == "log"
    lin = _main_axes(plots.plot_scaling(x, [("a", y)], xlabel="n", ylabel="t (s)", loglog=False))
    assert lin[0].get_xscale() == "linear"
    with pytest.raises(ValueError, match=r"series\[0\] y"):
        plots.plot_scaling(x, [("a", y[:2])], xlabel="n", ylabel="t (s)")


# --------------------------------------------------------------------------------------------
# Headless and threads
# --------------------------------------------------------------------------------------------


def test_figures_in_threads(tmp_path):
    fn, xi, acc = _sweep()
    errors: list[BaseException] = []

    def work(i: int) -> None:
        try:
            fig = plots.plot_metric_vs_fn(fn, xi, acc * (1 + i), title=f"thread {i}")
            _saved_png(fig, tmp_path, f"thread_{i}")
        except BaseException as exc:  # noqa: BLE001 - reported below
            errors.append(exc)

    threads = [threading.Thread(target=work, args=(i,)) for i in range(3)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert not errors


def _decoded(data: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(data)).convert("RGBA"))


def test_saved_png_has_savefigs_pixels(tmp_path):
    # save_figure draws a PNG once and writes it itself; matplotlib's own savefig (an
    # independent route: a layout draw, then a render) must give every pixel the same.
    # Log axes carry mathtext labels (10^-k), drawn twice to exercise the parse cache.
    fn, xi, acc, fdyn = _maps()
    psd_n = np.geomspace(0.01, 4.0, 400)
    psd = [("K = 2", psd_n, 8e-6 * (0.1 / psd_n) ** 2, 8e-6)]
    transparent = plots.plot_history(np.arange(5), np.arange(5.0))
    transparent.patch.set_alpha(0.0)  # keeps its alpha channel
    figures = {
        "psd": lambda: plots.plot_road_psd(psd),
        "psd_again": lambda: plots.plot_road_psd(psd, title="again"),
        "maps": lambda: plots.plot_design_maps(fn, xi, acc, fdyn, highlight=("x", 1.0, 0.3)),
        "transparent": lambda: transparent,
    }
    for name, build in figures.items():
        ours = _decoded(save_figure(build(), tmp_path / f"{name}.png").read_bytes())
        reference = io.BytesIO()
        build().savefig(reference, format="png", dpi=150)
        theirs = _decoded(reference.getvalue())
        assert ours.shape == theirs.shape, name
        np.testing.assert_array_equal(ours, theirs, err_msg=name)
    assert _decoded((tmp_path / "transparent.png").read_bytes())[..., 3].min() == 0


def test_module_imports_neither_pyplot_nor_simulator():
    # Its own imports, read from the source: the package __init__ may import the simulator,
    # this module must not need it.
    tree = ast.parse(Path(plots.__file__).read_text(encoding="utf-8"))
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imported |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            imported.add(node.module)
    forbidden = ("jax", "matplotlib.pyplot", "qcm_jax.simulate", "qcm_jax.spectral")
    assert not {m for m in imported if m.split(".")[0] == "jax" or m in forbidden}
    # pyplot's global state never gets loaded by drawing and saving a figure.
    code = (
        "import sys, numpy as np, io; from qcm_jax import plots; "
        "plots.plot_history(np.arange(3), np.arange(3.0)).savefig(io.BytesIO(), format='png'); "
        "sys.exit('matplotlib.pyplot' in sys.modules)"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False
    )
    assert done.returncode == 0, done.stdout + done.stderr


def test_saved_png_follows_savefig_settings(tmp_path):
    # A matplotlibrc's tight bounding box crops what savefig writes; save_figure follows it.
    import matplotlib

    with matplotlib.rc_context({"savefig.bbox": "tight"}):
        ours = _decoded(save_figure(plots.plot_history(np.arange(5), np.arange(5.0)),
                                    tmp_path / "tight.png").read_bytes())
        reference = io.BytesIO()
        plots.plot_history(np.arange(5), np.arange(5.0)).savefig(reference, format="png",
                                                                 dpi=150)
    np.testing.assert_array_equal(ours, _decoded(reference.getvalue()))
    assert ours.shape[:2] != (675, 1050)  # cropped, not the 7 × 4.5 in page


@pytest.mark.slow  # a fresh process that imports JAX and compiles a sweep: ~5 CPU seconds
def test_commands_without_figures_do_not_import_matplotlib(tmp_path):
    # A sweep told --no-figures never loads matplotlib (nor PIL): the plot modules are
    # imported only where a figure is drawn (optimize and reproduce import them lazily too).
    code = (
        "import sys; from qcm_jax.cli import main; "
        f"code = main(['sweep', '--fn', '1', '2', '--xi', '0.2', '--seeds', '1', '--length', "
        f"'20', '--no-figures', '--quiet', '--out', {str(tmp_path / 's')!r}]); "
        "loaded = sorted(m for m in sys.modules if m.split('.')[0] in ('matplotlib', 'PIL')); "
        "print(code, loaded); sys.exit(code or bool(loaded))"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=False
    )
    assert done.returncode == 0, done.stdout + done.stderr
