"""The subtask-focused reward formulation (thesis Section 3.3) as pure JAX: a leaf package.

- `SequentialTask` of `Potential` / `Gate` stages: Defs. 5 (composite potential), 6 (subtask
  rewards) and 7 (option reward), with the spec checks of Assumptions 1 and 2.
- `tolerance_potential`: Eq. (4.1) in its well-defined DM Control reading.
- Count-based exploration (Eq. 2.16): binnings, a dense count table, `count_and_bonus`.
"""

from seqsoac_jax.tasks.exploration import (
    AngleBins,
    FeatureBins,
    LogBins,
    UniformBins,
    count_and_bonus,
)
from seqsoac_jax.tasks.potentials import TANH_TOLERANCE_GAIN, tolerance_potential
from seqsoac_jax.tasks.stages import (
    OPTION_REWARDS,
    Gate,
    Potential,
    SequentialTask,
    all_option_rewards,
    option_reward_by_scheme,
    option_reward_from_subtask_rewards,
)

__all__ = [
    "OPTION_REWARDS",
    "TANH_TOLERANCE_GAIN",
    "AngleBins",
    "FeatureBins",
    "Gate",
    "LogBins",
    "Potential",
    "SequentialTask",
    "UniformBins",
    "all_option_rewards",
    "count_and_bonus",
    "option_reward_by_scheme",
    "option_reward_from_subtask_rewards",
    "tolerance_potential",
]
