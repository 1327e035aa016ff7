"""qcm_jax: a JAX-vectorized batch simulator and multi-objective optimizer for passive
quarter-car suspensions (2-DOF model, ISO 8608 roads, ISO 2631 comfort, tyre-load safety).

The public surface is small; everything else may change::

    import qcm_jax as q
    k_s, b_s = q.stiffness_damping(250.0, f_ns, xi)           # eq. 14
    metrics = q.simulate(q.Scenario(), k_s, b_s, seeds=range(32))
"""

from qcm_jax.road import RoadSpec, road_samples
from qcm_jax.simulate import Metrics, Scenario, simulate, trajectories
from qcm_jax.vehicle import Vehicle, frequency_ratio, stiffness_damping

__version__ = "0.1.0"

__all__ = [
    "Metrics",
    "RoadSpec",
    "Scenario",
    "Vehicle",
    "frequency_ratio",
    "road_samples",
    "simulate",
    "stiffness_damping",
    "trajectories",
]
