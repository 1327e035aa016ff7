"""qcm_jax: a JAX-vectorized batch simulator and multi-objective optimizer for passive
quarter-car suspensions (2-DOF model, ISO 8608 roads, ISO 2631 comfort, tyre-load safety).

The public surface is small; everything else may change::

    import qcm_jax as q
    k_s, b_s = q.stiffness_damping(250.0, f_ns, xi)           # eq. 14
    metrics = q.simulate(q.Scenario(), k_s, b_s, seeds=range(32))
    grid = q.run_sweep(q.Scenario(), f_ns, xi, seeds=range(32))   # labelled per-seed arrays

NSGA-II lives in :mod:`qcm_jax.nsga2` (generic) and the suspension problem in
:mod:`qcm_jax.optimize` (imported on demand: evosax is slow to import).
"""

from qcm_jax.road import RoadSpec, road_samples
from qcm_jax.simulate import Metrics, Scenario, simulate, trajectories
from qcm_jax.sweep import SweepResult, run_sweep
from qcm_jax.vehicle import Vehicle, frequency_ratio, stiffness_damping

__version__ = "0.1.0"

__all__ = [
    "Metrics",
    "RoadSpec",
    "Scenario",
    "Vehicle",
    "frequency_ratio",
    "road_samples",
    "run_sweep",
    "simulate",
    "stiffness_damping",
    "SweepResult",
    "trajectories",
]
