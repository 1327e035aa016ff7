"""Variation operators: SBX crossover, polynomial mutation and evosax's Gaussian mutation.

SBX and polynomial mutation follow pymoo 0.6 (`cross_sbx`, `mut_pm`) so that
`mutation="polynomial"` reproduces pymoo's NSGA-II (tests/test_nsga2_suite.py compares the
children's distributions with pymoo's functions); PM is written so that it keeps moving a
variable near its bound in float32 (see `polynomial_from_bits`). The Gaussian mutation is evosax's
`simple_ga.mutation(key, x, std) = x + std * normal`, with the step size scaled to each
variable's range and adapted over the run, either by Rechenberg's one-fifth success rule (as
evosax's MR15_GA) or by log-normal self-adaptation of a per-individual step (as SAMR_GA).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = [
    "uniform_from_bits",
    "sbx_crossover",
    "sbx_rows_from_bits",
    "polynomial_mutation",
    "gaussian_mutation",
    "gaussian_noise",
    "one_fifth_rule",
    "self_adapted_sigma",
]


def _power(base: jax.Array, exponent: float) -> jax.Array:
    """base ** exponent for base >= 0: repeated multiplication for a (static) integer exponent,
    else exp(exponent * log(base)), which XLA:CPU vectorizes (its `pow` ran at about half the
    speed; both are within 1.2e-7 relative of numpy's float64 power on SBX's values)."""
    if float(exponent).is_integer():
        return jax.lax.integer_pow(base, int(exponent))
    return jnp.exp(exponent * jnp.log(base))


def _sbx_betaq(u: jax.Array, beta: jax.Array, eta: float) -> jax.Array:
    """Spread factor of the bounded SBX (Deb & Agrawal 1995; Deb's bounded variant)."""
    alpha = 2.0 - 1.0 / _power(beta, eta + 1.0)
    inner = jnp.where(u <= 1.0 / alpha, u * alpha, 1.0 / (2.0 - u * alpha))
    return _power(inner, 1.0 / (eta + 1.0))


def uniform_from_bits(bits: jax.Array, dtype) -> jax.Array:
    """Uniform numbers in [0, 1) from raw uint32 bits (24-bit resolution, like jax's float32)."""
    return (bits >> 8).astype(dtype) * 2.0**-24


def sbx_crossover(
    key: jax.Array,
    parent_1: jax.Array,
    parent_2: jax.Array,
    lower: jax.Array,
    upper: jax.Array,
    *,
    prob: float = 0.9,
    eta: float = 15.0,
) -> tuple[jax.Array, jax.Array]:
    """Simulated binary crossover of paired parents, pymoo's defaults.

    Each mating crosses with probability `prob`; then each variable with probability 0.5
    (skipped where the parents are within 1e-14); the two children are swapped with
    probability 0.5 per variable and clipped to the bounds.

    Args:
        key: PRNG key.
        parent_1, parent_2: (n_matings, n_var) parents.
        lower, upper: (n_var,) bounds.
        prob: probability that a mating crosses at all.
        eta: distribution index.

    Returns:
        Two (n_matings, n_var) arrays of children.
    """
    key_mating, key_var = jax.random.split(key)
    n_matings = parent_1.shape[0]
    return sbx_from_bits(
        jax.random.bits(key_mating, (n_matings,), jnp.uint32),
        jax.random.bits(key_var, parent_1.shape, jnp.uint32),
        parent_1, parent_2, lower, upper, prob=prob, eta=eta,
    )


def sbx_from_bits(mating_bits, variable_bits, parent_1, parent_2, lower, upper, *, prob, eta):
    """`sbx_crossover` on pre-drawn uint32 bits: (n_matings,) and (n_matings, n_var)."""
    children = sbx_rows_from_bits(
        mating_bits, variable_bits, jnp.concatenate([parent_1, parent_2]),
        jnp.concatenate([parent_2, parent_1]), lower, upper, prob=prob, eta=eta,
    )
    return jnp.split(children, 2)


def sbx_rows_from_bits(mating_bits, variable_bits, own, other, lower, upper, *, prob, eta):
    """SBX's children as one (2 n_matings, n_var) array: row k < n_matings is mating k's first
    child (`own` row k its first parent, `other` its second), row n_matings + k its second
    child (`own` the second parent, `other` the first); the bits are mating k's for both.
    The same numbers as pymoo's `cross_sbx`, which computes both spread factors for both
    children: a child takes one of them (the lower child the lower one, as pymoo's c1 before
    its exchange), so only that one is computed here.
    """
    dtype = own.dtype
    n_matings = mating_bits.shape[0]
    mating_bits = jnp.concatenate([mating_bits, mating_bits])
    variable_bits = jnp.concatenate([variable_bits, variable_bits])
    second = (jnp.arange(2 * n_matings) >= n_matings)[:, None]
    mates = uniform_from_bits(mating_bits, dtype)[:, None] < prob
    # One 32-bit draw per variable serves three purposes (random numbers dominate the cost at
    # small populations): bit 31 decides the crossover, bit 30 the swap, the low 24 bits give u.
    cross = mates & ((variable_bits >> 31) == 1)
    # Unswapped, the first child takes the lower spread, the second the upper.
    upper_child = (((variable_bits >> 30) & 1) == 1) != second
    u = (variable_bits & 0xFFFFFF).astype(dtype) * 2.0**-24
    cross = cross & (jnp.abs(own - other) > 1e-14) & (upper > lower)
    y1 = jnp.minimum(own, other)
    y2 = jnp.maximum(own, other)
    delta = jnp.where(cross, y2 - y1, 1.0)
    gap = jnp.where(upper_child, upper - y2, y1 - lower)
    betaq = _sbx_betaq(u, 1.0 + 2.0 * gap / delta, eta)
    child_low = 0.5 * ((y1 + y2) - betaq * delta)
    child_high = 0.5 * ((y1 + y2) + betaq * delta)
    child = jnp.where(cross, jnp.where(upper_child, child_high, child_low), own)
    return jnp.clip(child, lower, upper)


def _default_prob_var(n_var: int, prob_var: float | None) -> float:
    return min(0.5, 1.0 / n_var) if prob_var is None else prob_var


def polynomial_mutation(
    key: jax.Array,
    x: jax.Array,
    lower: jax.Array,
    upper: jax.Array,
    *,
    eta: float = 20.0,
    prob_var: float | None = None,
) -> jax.Array:
    """Bounded polynomial mutation (Deb & Goyal 1996) as pymoo's `PM(eta=20)`.

    Args:
        key: PRNG key.
        x: (pop, n_var) solutions inside the bounds.
        lower, upper: (n_var,) bounds.
        eta: distribution index.
        prob_var: probability of mutating each variable; None: min(0.5, 1 / n_var).

    Returns:
        (pop, n_var) mutated solutions, clipped to the bounds.
    """
    bits = jax.random.bits(key, x.shape, jnp.uint32)
    return polynomial_from_bits(bits, x, lower, upper, eta=eta, prob_var=prob_var)


def polynomial_from_bits(bits, x, lower, upper, *, eta, prob_var):
    """`polynomial_mutation` on pre-drawn (pop, n_var) uint32 bits."""
    prob_var = _default_prob_var(x.shape[1], prob_var)
    span = jnp.where(upper > lower, upper - lower, 1.0)
    # One uniform draw r decides whether to mutate (r < prob_var) and, rescaled, gives u.
    r = uniform_from_bits(bits, x.dtype)
    mutate = (r < prob_var) & (upper > lower)
    u = r / prob_var
    # pymoo's two branches are one formula: u <= 0.5 moves down with (u, delta to lower),
    # u > 0.5 moves up with (1 - u, delta to upper) and the opposite sign:
    #   w = (1 - 2 v) (1 - (1 - delta)^m),  step = (1 - w)^(1/m) - 1,  m = eta + 1.
    # Both use three-term series where their argument is small: the direct form rounds
    # 1 - delta to 1 for delta below float32's 6e-8 and the step to 0, a floor pymoo meets only
    # at float64's 1e-16; ZDT6's g = 1 + 9 mean(x)^(1/4) turned that floor into an 8 % loss of
    # hypervolume. (log1p / expm1 do the same, at twice the cost of the step on XLA:CPU.)
    down = u <= 0.5
    v = jnp.where(down, u, 1.0 - u)
    delta = jnp.where(down, x - lower, upper - x) / span
    m = eta + 1.0
    a = 1.0 / m
    # Relative error of the series below the switch points: ~C(m, 4) delta^3 / m < 3e-7 and
    # ~w^3 / 8 < 2e-7 at eta = 20.
    lost = jnp.where(
        delta < 1e-3,
        m * delta * (1.0 - (m - 1.0) / 2.0 * delta * (1.0 - (m - 2.0) / 3.0 * delta)),
        1.0 - _power(1.0 - delta, m),
    )
    w = (1.0 - 2.0 * v) * lost
    step = jnp.where(
        w < 1e-2,
        -w * a * (1.0 + w * (1.0 - a) / 2.0 * (1.0 + w * (2.0 - a) / 3.0)),
        _power(1.0 - w, a) - 1.0,
    )
    mutated = jnp.clip(x + jnp.where(down, step, -step) * span, lower, upper)
    return jnp.where(mutate, mutated, x)


def gaussian_mutation(
    key: jax.Array,
    x: jax.Array,
    sigma: jax.Array,
    lower: jax.Array,
    upper: jax.Array,
    *,
    prob_var: float | None = None,
    scale: jax.Array | None = None,
) -> jax.Array:
    """evosax's Gaussian mutation with std = sigma * scale (default: upper - lower), clipped.

    Args:
        key: PRNG key.
        x: (pop, n_var) solutions.
        sigma: (pop,) step size of each individual, in units of `scale`.
        lower, upper: (n_var,) bounds.
        prob_var: probability of mutating each variable; None: min(0.5, 1 / n_var), as PM.
        scale: (n_var,) unit of each variable's step, in its own units; None: its range
            (NSGA-II's "mixed" passes the population's standard deviation of each variable).

    Returns:
        (pop, n_var) mutated solutions, clipped to the bounds.
    """
    key_mask, key_normal = jax.random.split(key)
    bits = jax.random.bits(key_mask, x.shape, jnp.uint32)
    noise = gaussian_noise(key_normal, x.shape)
    return gaussian_from_bits(noise, bits, x, sigma, lower, upper, prob_var=prob_var,
                              scale=scale)


def gaussian_noise(key: jax.Array, shape) -> jax.Array:
    """evosax's Gaussian mutation of the origin with unit step: its N(0, 1) draw.

    Drawn apart from the solutions so that NSGA-II can draw a whole chunk of generations'
    noise ahead of its loop (see `_algorithm._chunk_draws`); `x + std * noise` is then exactly
    evosax's `mutation(key, x, std)`. In JAX's default float: evosax draws in it, so the
    algorithm's random stream (not any simulation) changes with the global jax_enable_x64
    flag; for a given flag it is bit-reproducible.
    """
    # Imported where it is traced (~0.4 s, flax and optax with it): a process that loads
    # NSGA-II's kept programs (qcm_jax.programs) never traces this, so never pays for it.
    from evosax.algorithms.population_based.simple_ga import mutation

    return mutation(key, jnp.zeros(shape, jnp.result_type(float)), 1.0)


def gaussian_from_bits(noise, bits, x, sigma, lower, upper, *, prob_var, scale=None):
    """`gaussian_mutation` from pre-drawn N(0, 1) noise and (pop, n_var) uint32 mask bits;
    `scale` (n_var,) replaces the range upper - lower as the unit of sigma."""
    prob_var = _default_prob_var(x.shape[1], prob_var)
    mutate = uniform_from_bits(bits, x.dtype) < prob_var
    scale = upper - lower if scale is None else scale
    std = jnp.where(mutate, sigma[:, None] * scale, 0.0)
    mutated = (x + std * noise).astype(x.dtype)  # evosax: x + std * normal
    return jnp.clip(mutated, lower, upper)


def one_fifth_rule(
    sigma: jax.Array,
    success_rate: jax.Array,
    *,
    factor: float = 1.2,
    target: float = 0.2,
    sigma_min: float = 1e-5,
    sigma_max: float = 0.5,
) -> jax.Array:
    """Rechenberg's one-fifth rule (as evosax's MR15_GA, with a gentler factor than its 2).

    Success is an offspring surviving into the next population; the step grows when more than
    `target` of the offspring survive and shrinks otherwise.
    """
    sigma = jnp.where(success_rate > target, sigma * factor, sigma / factor)
    return jnp.clip(sigma, sigma_min, sigma_max)


def self_adapted_sigma(
    key: jax.Array,
    sigma_parent_1: jax.Array,
    sigma_parent_2: jax.Array,
    *,
    tau: float,
    sigma_min: float = 1e-5,
    sigma_max: float = 0.5,
) -> jax.Array:
    """Log-normal self-adaptation: child step = geometric mean of its parents' * exp(tau N(0,1)).

    Selection then keeps the steps that produced surviving offspring (Schwefel's (mu + lambda)
    self-adaptation; evosax's SAMR_GA uses the same idea with a uniform exponent).
    """
    base = jnp.sqrt(sigma_parent_1 * sigma_parent_2)
    sigma = base * jnp.exp(tau * jax.random.normal(key, base.shape, base.dtype))
    return jnp.clip(sigma, sigma_min, sigma_max).astype(base.dtype)
