"""Machine model of the wheel loader: Z-bar linkage geometry, kinematics and quasi-static equilibrium.

``configs/loader.toml`` → :class:`LoaderModel` (:mod:`.model`); joints (s, θ1, θ2) ↔ tip pose
(x_b, z_b, Φ), rates and the Z-bar closure (:mod:`.kinematics`); cylinder pressures ↔ tip force
(F^T, F^N), hinge forces and payload (:mod:`.statics`).  Frames, sensors and equations:
``docs/machine.md``.  Depends only on :mod:`wlctl.config` and :mod:`wlctl.soil.params` (g).
"""

from .kinematics import (
    Linkage,
    bell_crank_angle,
    boom_angle_range,
    bucket_angle_range,
    bucket_tip_velocity,
    check_reachable,
    cylinder_lengths,
    forward,
    inverse,
    is_reachable,
    jacobian,
    joint_rates,
    joint_rates_from_bucket_rates,
    linkage,
    tip_rates,
    tip_reachable,
)
from .model import Cylinder, LoaderModel, load_loader, model_from_dict
from .statics import (
    Balance,
    PayloadEstimate,
    TipForce,
    balance,
    cylinder_forces,
    cylinder_forces_for_tip_force,
    estimate_payload,
    estimate_payload_from_pressures,
    potential_energy,
    pressures_for_tip_force,
    soil_force_vector,
    tip_force,
    tip_force_from_hinge_forces,
    tip_force_from_pressures,
)

__all__ = [
    "Balance", "Cylinder", "Linkage", "LoaderModel", "PayloadEstimate", "TipForce", "balance", "bell_crank_angle",
    "boom_angle_range", "bucket_angle_range", "bucket_tip_velocity", "check_reachable", "cylinder_forces",
    "cylinder_forces_for_tip_force", "cylinder_lengths", "estimate_payload", "estimate_payload_from_pressures",
    "forward", "inverse", "is_reachable", "jacobian", "joint_rates", "joint_rates_from_bucket_rates", "linkage",
    "load_loader", "model_from_dict", "potential_energy", "pressures_for_tip_force", "soil_force_vector", "tip_force",
    "tip_force_from_hinge_forces", "tip_force_from_pressures", "tip_rates", "tip_reachable",
]
