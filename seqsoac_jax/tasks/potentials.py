"""Distance-shaped potentials: Eq. (4.1) in a reading that keeps Def. 1 true.

Eq. (4.1) as printed, `1 - tanh(arctanh(sqrt(0.95)/scale * d))`, is the line
`1 - sqrt(0.95)·d/scale` (tanh undoes arctanh): it reaches 0 at d = scale/sqrt(0.95) (≈ 0.82 m at
the thesis's scale 0.8) and is NaN past it, where arctanh leaves its domain, so it breaks Def. 1
(bounded, positive). The thesis's tasks come from DM Control, whose
`rewards.tolerance(d, bounds=(0, 0), margin=scale, value_at_margin=0.05, sigmoid='tanh_squared')`
is `1 - tanh(arctanh(sqrt(0.95)) · d/scale)**2`; that is the reading implemented here:
Φ(0) = 1, Φ(scale) = 0.05, strictly decreasing in d and positive everywhere.

It is evaluated as sech² (`1/cosh(z)**2`), the same function, which stays positive in float32
until z ≈ 44 (d ≈ 24·scale), where `1 - tanh(z)**2` already rounds to 0 at z ≈ 9.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

# arctanh(sqrt(1 - value_at_margin)) with value_at_margin = 0.05: Φ(scale) = 0.05.
TANH_TOLERANCE_GAIN = float(np.arctanh(np.sqrt(0.95)))


def tolerance_potential(d: jax.Array, scale: float, multiplier: float = 1.0) -> jax.Array:
    """multiplier · (1 - tanh(arctanh(√0.95) · d / scale)²): Eq. (4.1), DM Control's reading."""
    if scale <= 0:
        raise ValueError(f"tolerance_potential needs scale > 0, got {scale}")
    z = TANH_TOLERANCE_GAIN * jnp.asarray(d, jnp.float32) / scale
    return multiplier * jnp.square(1.0 / jnp.cosh(z))
