"""The nominal physics model of the rig: parameters, kinematics, 2-DOF dynamics, reaction wrench, aero, linearisation.

Typical use::

    from rig.model import RigModel, load_params
    model = RigModel(load_params())            # or RigModel() for the defaults
    dd1, dd2 = model.accelerations(phi1, phi2, dphi1, dphi2, i1_a, i2_a)      # fast scalar (simulator)
    currents, wrench = model.inverse_dynamics(phi, dphi, ddphi)               # vectorised, (n, 2) each
    w = model.reaction_wrench_scalar(phi1, phi2, dphi1, dphi2, ddphi1, ddphi2)

See docs/model.md for frames, signs and the decisions taken where the report is silent.
"""

from rig.model.aero import aero_coefficients, aero_crank_torques, aero_loads
from rig.model.dynamics import RigModel, Trajectory
from rig.model.kinematics import (
    Geometry,
    KinematicsError,
    fourbar_state,
    phase_sweep,
    wing_centre_m,
    wing_kinematics,
)
from rig.model.linear import Frequencies, LinearModel, bode_plot, frequencies, linearise
from rig.model.params import ModelParams, ModelParamsError, default_params, load_params, params_from_dict
from rig.model.wrench import reaction_wrench, transport_wrench

__all__ = [
    "Frequencies", "Geometry", "KinematicsError", "LinearModel", "ModelParams", "ModelParamsError", "RigModel",
    "Trajectory", "aero_coefficients", "aero_crank_torques", "aero_loads", "bode_plot", "default_params",
    "fourbar_state", "frequencies", "linearise", "load_params", "params_from_dict", "phase_sweep",
    "reaction_wrench", "transport_wrench", "wing_centre_m", "wing_kinematics",
]
