"""Figures for any vehicle: the safety line sits at 25 % of the scenario's F_stat, not at the
paper's 625 N, in every figure that draws it (Figs. 6–8 and the design maps), whichever command
made it (sweep, optimize, reproduce)."""

from __future__ import annotations

import numpy as np
import pytest

from qcm_jax import cli, plots

from _runs import SMALL_OPTIMIZE

# m_s = 400 kg: F_stat = 4,000 N, safety limit 1,000 N (the paper's car: 2,500 N, 625 N).
HEAVY = ["--sprung-mass", "400", "--length", "30", "--quiet"]
LIMIT = 1000.0
DRAWN = ("plot_metric_vs_fn", "plot_design_maps", "plot_pareto")


@pytest.fixture
def drawn(monkeypatch):
    """Every figure the commands draw with a safety line, by function name (called through
    the package or from the plots module that assembles a command's figures)."""
    figures = {name: [] for name in DRAWN}
    for name in DRAWN:
        real = getattr(plots, name)

        def spy(*args, _real=real, _name=name, **kwargs):
            fig = _real(*args, **kwargs)
            figures[_name].append(fig)
            return fig

        monkeypatch.setattr(plots, name, spy)
        for module in (plots.sweeps, plots.fronts):
            if getattr(module, name, None) is real:
                monkeypatch.setattr(module, name, spy)
    return figures


def _texts(fig) -> str:
    legends = list(fig.legends) + [ax.get_legend() for ax in fig.axes if ax.get_legend()]
    parts = [t.get_text() for ax in fig.axes for t in ax.texts]
    parts += [t.get_text() for leg in legends for t in leg.get_texts()]
    return "\n".join(parts)


def _threshold_values(fig) -> set[float]:
    values = set()
    for ax in fig.axes:
        for line in ax.get_lines():
            if line.get_gid() == "threshold":
                x, y = (np.asarray(d, float) for d in line.get_data())
                values.add(float(y[0]) if np.ptp(y) == 0 and np.ptp(x) > 0 else float(x[0]))
    return values


def _check_safety_figures(figures, expected: dict) -> None:
    for name, count in expected.items():
        assert len(figures[name]) == count, (name, len(figures[name]))
        for fig in figures[name]:
            text = _texts(fig)
            assert f"{LIMIT:g} N" in text and "625 N" not in text, (name, text)
            if name != "plot_design_maps":  # maps draw it as a contour and a colour-bar mark
                assert any(v == pytest.approx(LIMIT) for v in _threshold_values(fig)), name


def test_sweep_figures_use_the_scenarios_limit(drawn, tmp_path):
    argv = ["sweep", *HEAVY, "--fn", "0.5:3:5", "--xi", "0.1:0.9:5", "--out", str(tmp_path / "s")]
    assert cli.main(argv) == 0
    figs = {"plot_metric_vs_fn": [f for f in drawn["plot_metric_vs_fn"]
                                  if "tyre force" in f.axes[0].get_ylabel()],
            "plot_design_maps": drawn["plot_design_maps"]}
    _check_safety_figures(figs, {"plot_metric_vs_fn": 1, "plot_design_maps": 1})


def test_optimize_front_uses_the_scenarios_limit(drawn, tmp_path, x64_off):
    # SMALL_OPTIMIZE's car is HEAVY's; the run is tests/test_float32_path.py's (one compile).
    assert cli.main([*SMALL_OPTIMIZE, "--out", str(tmp_path / "o")]) == 0
    _check_safety_figures(drawn, {"plot_pareto": 1})


@pytest.mark.slow  # > 15 s; covered in CI by the cheaper tests beside it
def test_reproduce_figures_use_the_scenarios_limit(drawn, tmp_path):
    argv = ["reproduce", *HEAVY, "--pop", "8", "--generations", "1", "--seeds", "1",
            "--grid-fn", "0", "--out", str(tmp_path / "r")]
    assert cli.main(argv) == 0
    figs = {"plot_metric_vs_fn": [f for f in drawn["plot_metric_vs_fn"]
                                  if "tyre force" in f.axes[0].get_ylabel()],
            "plot_pareto": drawn["plot_pareto"]}
    _check_safety_figures(figs, {"plot_metric_vs_fn": 1, "plot_pareto": 1})


def test_the_plot_functions_draw_the_limit_they_are_given():
    fn, xi = np.linspace(0.5, 3, 6), np.array([0.2, 0.5])
    fig = plots.plot_metric_vs_fn(fn, xi, np.full((2, 6), 800.0), metric="fdyn",
                                  fdyn_limit=LIMIT)
    assert _threshold_values(fig) == {LIMIT}
    fig = plots.plot_pareto([("front", [0.2, 0.3], [900.0, 700.0])], fdyn_limit=LIMIT)
    assert LIMIT in _threshold_values(fig)
    fig = plots.plot_design_maps(np.linspace(0.5, 3, 5), np.linspace(0.1, 0.9, 5),
                                 np.full((5, 5), 0.3), np.linspace(500, 1500, 25).reshape(5, 5),
                                 fdyn_limit=LIMIT)
    assert "threshold 1000 N" in _texts(fig)
