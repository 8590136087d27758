"""The paper's control laws as pure step functions (no I/O): see ``laws``."""

from hilbridge.control.laws import (
    LAWS, ControllerParams, ControllerState, Desired, StepInfo, initial_state, make_params, missed, step,
)

__all__ = ["LAWS", "ControllerParams", "ControllerState", "Desired", "StepInfo", "initial_state",
           "make_params", "missed", "step"]
