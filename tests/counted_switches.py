"""The toy task with the count bonus of Eq. 2.16, for the learner's and the sharded run's tests."""

from envs.switches import Switches
from seqsoac_jax.tasks import FeatureBins, UniformBins


class CountedSwitches(Switches):
    """Switches with the count bonus on option 1 over a single cell: the k-th visit of option 1
    earns ξ / sqrt(k), and shards' visits are ranked across devices (`count_and_bonus`)."""

    count_bins = FeatureBins([UniformBins(0.0, 1.0, 1)])
    count_xi = 10.0
    bonus_option = 1
