"""NSGA-II (Deb et al. 2002) in JAX: generic, knows nothing about vehicles.

`minimize(objective, lower, upper, ...)` is the entry point; `init` / `step` drive the
compiled generation yourself; `state_to_arrays` / `state_from_arrays` checkpoint a run;
`hypervolume` measures a front of any number of objectives (numpy, outside jit),
`hypervolume_2d` one of two objectives under jit.
"""

from ._algorithm import DEFAULT_MUTATION, MUTATIONS, History, Options, Result, State, init, step
from ._crowding import crowding_distance
from ._indicators import hypervolume, hypervolume_2d, spread
from ._minimize import final_front, minimize, state_from_arrays, state_to_arrays
from ._selection import binary_tournament, duplicate_rows, mating_pairs, survivors
from ._sorting import constrained_rank, nondominated_rank
from ._variation import polynomial_mutation, sbx_crossover

__all__ = [
    "minimize",
    "init",
    "step",
    "Options",
    "State",
    "History",
    "Result",
    "MUTATIONS",
    "DEFAULT_MUTATION",
    "state_to_arrays",
    "state_from_arrays",
    "final_front",
    "nondominated_rank",
    "constrained_rank",
    "crowding_distance",
    "binary_tournament",
    "mating_pairs",
    "duplicate_rows",
    "survivors",
    "sbx_crossover",
    "polynomial_mutation",
    "hypervolume",
    "hypervolume_2d",
    "spread",
]
