"""Pipelines: training, collection and reproduction, each a config object plus named steps.

* :mod:`~sb3_egonav.pipelines.train_policy` — RecurrentPPO training of a PointNav policy.
* :mod:`~sb3_egonav.pipelines.bc` — behaviour cloning and DAgger from the shortest-path expert.
* :mod:`~sb3_egonav.pipelines.collect` — egomotion datasets for visual odometry.
* :mod:`~sb3_egonav.pipelines.train_odometer` — training a visual odometer on such a dataset.
* :mod:`~sb3_egonav.pipelines.reproduce` — the paper's tables on our houses, end to end.
* :mod:`~sb3_egonav.pipelines.reproduce_estimate` — how long that takes, from rates measured here.

They sit above the library (environments, odometry, policies, agents, evaluation) and import
from it, never the other way round.
"""
