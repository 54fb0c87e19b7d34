"""Closed-loop controllers compared with the optimal landings: nonlinear MPC tracking an optimal
path (the paper's section 4), feedback from a learned value function (its section 5), and a
learned state feedback trained by sampling the states its own closed loops visit (issue 25)."""

from ._adaptive import MassAdaptiveFeedback
from ._cli import SHIPPED_BLEND, shipped_blend
from ._closed_loop import ClosedLoopSimulator, Flights, FlightStatus, flight_messages, fly
from ._dataset import solve_states
from ._dynamic import AbstractDynamicFeedback, StaticFeedback, as_dynamic
from ._features import costate_turned_back, features, turned_to_zero_yaw
from ._fit import FitHistory, feedback_loss, fit_feedback
from ._guess import closed_loop_guess
from ._io import (
    DEFAULT_CONTROLLER_PATH,
    DEFAULT_VALUE_PATH,
    default_controller,
    default_value_feedback,
    load_controller,
    save_controller,
)
from ._lqr import HoverLQR, care, hover_lqr
from ._mpc import (
    MPC,
    ClosedLoop,
    HorizonSolution,
    MPCWeights,
    TrackingReference,
    default_weights,
    reference_from_costates,
)
from ._mpc_flights import fly_mpc
from ._network import LearnedFeedback, make_feedback_network, training_targets, with_terminal_regulator
from ._sampling import SamplingConfig, choose_visited_states, pairs_of, train_controller, train_round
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
    "SHIPPED_BLEND",
    "SamplingConfig",
    "choose_visited_states",
    "fly_mpc",
    "pairs_of",
    "shipped_blend",
    "train_controller",
    "train_round",
    "AbstractDynamicFeedback",
    "MassAdaptiveFeedback",
    "StaticFeedback",
    "as_dynamic",
    "ClosedLoop",
    "ClosedLoopSimulator",
    "DEFAULT_CONTROLLER_PATH",
    "DEFAULT_VALUE_PATH",
    "FitHistory",
    "FlightStatus",
    "Flights",
    "HoverLQR",
    "LearnedFeedback",
    "care",
    "closed_loop_guess",
    "costate_turned_back",
    "default_controller",
    "default_value_feedback",
    "features",
    "feedback_loss",
    "fit_feedback",
    "flight_messages",
    "fly",
    "hover_lqr",
    "load_controller",
    "make_feedback_network",
    "save_controller",
    "solve_states",
    "training_targets",
    "turned_to_zero_yaw",
    "with_terminal_regulator",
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
