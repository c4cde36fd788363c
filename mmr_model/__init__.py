"""The robot: description (Table A1), kinematics (eqs. 16-19), constrained dynamics (eqs. 6-13).

Shared by the server and the emulator; neither imports the other.
"""

from .description import DescriptionError, RobotDescription, default_description_path, load_description
from .dynamics import (
    ReducedModel,
    RobotModel,
    Workspace,
    build_model,
    constraint_matrix,
    coriolis_matrix,
    friction_force,
    gravity_vector,
    inertia_matrix,
    kinetic_energy,
    motorization_matrix,
    potential_energy,
    q_dot,
    reduced_forward_dynamics,
    reduced_inverse_dynamics,
    reduced_model,
    selection_matrix,
    selection_matrix_dot,
)
from .kinematics import (
    IKError,
    Kinematics,
    OutOfReachError,
    ee_jacobian,
    ee_pose,
    ee_positions,
    forward_kinematics,
    inverse_kinematics,
    inverse_kinematics_many,
)
from .wheels import N_WHEELS, combine_wheel_torques, split_wheel_torques


def load_model(path=None) -> RobotModel:
    """Load a description file (default: the bundled youBot) and build its model."""
    return build_model(load_description(path))


__all__ = [
    "N_WHEELS",
    "combine_wheel_torques",
    "split_wheel_torques",
    "DescriptionError",
    "IKError",
    "Kinematics",
    "OutOfReachError",
    "ReducedModel",
    "RobotDescription",
    "RobotModel",
    "Workspace",
    "build_model",
    "constraint_matrix",
    "coriolis_matrix",
    "default_description_path",
    "ee_jacobian",
    "ee_pose",
    "ee_positions",
    "forward_kinematics",
    "friction_force",
    "gravity_vector",
    "inertia_matrix",
    "inverse_kinematics",
    "inverse_kinematics_many",
    "kinetic_energy",
    "load_description",
    "load_model",
    "motorization_matrix",
    "potential_energy",
    "q_dot",
    "reduced_forward_dynamics",
    "reduced_inverse_dynamics",
    "reduced_model",
    "selection_matrix",
    "selection_matrix_dot",
]
