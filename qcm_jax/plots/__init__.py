"""Figures: road profiles, spectra, wheel load, frequency responses, sweeps, maps, Pareto fronts.

Every function takes plain NumPy arrays (results are computed elsewhere and passed in; this module
never runs a simulation) and returns a :class:`matplotlib.figure.Figure` built with the
object-oriented API, so it works headless and in threads (no pyplot state). Save it with
``qcm_jax.files.save_figure(fig, path, dpi=150)``.

Conventions shared by all figures:

- ``title`` is the scenario line (for example ``"K = 2, v = 30 m/s, L = 250 m, 32 road seeds"``);
  it is printed under the figure's own heading, which names the quantity and the paper figure.
- The paper's thresholds are drawn and labelled: 0.315 m/s² ("comfortable", ISO 2631 / Table 1)
  and the safety limit F_dyn ≤ 25 % of F_stat (safety margin R ≥ 0.75, eqs. 3 and 19): 625 N
  for the paper's vehicle, ``fdyn_limit`` for any other (callers pass their scenario's).
- Categorical colours are the Okabe–Ito colour-blind-safe palette; ordered families (damping
  ratios) use viridis.
- Shape errors raise ``ValueError`` naming the argument before anything is drawn.
"""

from qcm_jax.plots._base import FDYN_LIMIT
from qcm_jax.plots.roads import plot_roads, plot_road_psd, plot_road_sets, plot_road_set_psds
from qcm_jax.plots.responses import (design_label, plot_wheel_load, plot_frequency_response,
                                     plot_design_responses)
from qcm_jax.plots.sweeps import (plot_metric_vs_fn, plot_design_map, plot_design_maps,
                                  sweep_figures)
from qcm_jax.plots.fronts import plot_pareto, plot_history, plot_scaling
from qcm_jax.plots.objectives import METRIC_LABELS, plot_objectives

__all__ = [
    "FDYN_LIMIT",
    "plot_roads",
    "plot_road_psd",
    "plot_road_sets",
    "plot_road_set_psds",
    "design_label",
    "plot_wheel_load",
    "plot_frequency_response",
    "plot_design_responses",
    "plot_metric_vs_fn",
    "plot_design_map",
    "plot_design_maps",
    "sweep_figures",
    "plot_pareto",
    "plot_history",
    "plot_scaling",
    "plot_objectives",
    "METRIC_LABELS",
]
