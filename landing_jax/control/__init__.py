"""Closed-loop controllers compared with the optimal landings: nonlinear MPC tracking an optimal
path (the paper's section 4) and feedback from a learned value function (its section 5)."""

from ._mpc import (
    MPC,
    ClosedLoop,
    HorizonSolution,
    MPCWeights,
    TrackingReference,
    default_weights,
    reference_from_costates,
)
from ._value_feedback import (
    TrainingHistory,
    ValueClosedLoop,
    ValueFeedback,
    ValueNetwork,
    costate_scale,
    make_value_network,
    train_value_network,
    value_network_losses,
)

__all__ = [
    "ClosedLoop",
    "HorizonSolution",
    "MPC",
    "MPCWeights",
    "TrackingReference",
    "TrainingHistory",
    "ValueClosedLoop",
    "ValueFeedback",
    "ValueNetwork",
    "costate_scale",
    "default_weights",
    "make_value_network",
    "reference_from_costates",
    "train_value_network",
    "value_network_losses",
]
