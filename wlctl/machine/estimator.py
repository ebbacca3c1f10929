"""One cycle of the input side: the machine's inputs → filtered joints and pressures → tip pose, rates and forces.

``InputEstimator.update`` runs every 10 ms on the control loop's hot path (no allocation-heavy
work): the cycle's newest machine values (:class:`wlctl.canbus.messages.MachineInputs`) feed the joint filter
(travel distance/speed, boom and bucket angle/rate) and the pressure filter (four hinge-cylinder
pressures) of :mod:`.filters`; the filtered values go through the kinematics (tip pose and
rates) and the quasi-static equilibrium (tip forces F^T, F^N in the T–N bucket frame, hinge
forces F_H1, F_H2) of :mod:`.kinematics` / :mod:`.statics`, and the payload estimate of the
bucket hanging free.  The cylinder forces the statics take are the measured ones less the friction and offset of
:attr:`InputEstimator.friction` (:mod:`.friction`, eq. 1; none by default).  Frames, signs, units: docs/model.md,
docs/machine.md.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..canbus.messages import MachineInputs
from . import kinematics, statics
from .friction import CylinderFriction, cylinder_rates
from .filters import FilterSettings, joint_filter, pressure_filter
from .model import LoaderModel


@dataclass(frozen=True)
class Estimate:
    """The estimated machine state of one cycle (SI units; pose in the pile frame)."""

    joints: tuple[float, float, float]  # travel distance s (m), boom angle θ1, bucket angle θ2 (rad)
    joint_rates: tuple[float, float, float]  # m/s, rad/s, rad/s
    pose: tuple[float, float, float]  # x_b (m), z_b (m), Φ (rad)
    tip_rates: tuple[float, float, float]  # ẋ_b, ż_b (m/s), Φ̇ (rad/s)
    pressures: tuple[float, float, float, float]  # lift head, lift rod, tilt head, tilt rod (Pa)
    F_T: float  # N, tangential tip force, positive resisting
    F_N: float  # N, normal tip force, positive pressing the floor down
    F_H1: tuple[float, float]  # N, force on the bucket at the hinge pin H (x, z)
    F_H2: tuple[float, float]  # N, force on the bucket at the tilt-link pin K (x, z)
    payload_hanging: float  # kg, payload that balances the cylinder forces if no soil force acts
    force_conditioning: float  # |sin∠HEA| of the tip-force solve (statics.TipForce.sin_HEA): 0 singular, 1 best
    ready: bool  # every input channel has been measured at least once


class InputEstimator:
    """Filters and statics of the input side for one machine; ``update`` once per control period."""

    def __init__(self, model: LoaderModel, settings: FilterSettings):
        self.model = model
        self.joints = joint_filter(settings)
        self.pressures = pressure_filter(settings)
        self._last: Estimate | None = None
        self.statics_errors = 0  # cycles whose joint estimate did not close the linkage (last estimate kept)
        #: (lift, tilt) friction and offset taken off the measured cylinder forces (wlctl.machine.friction, eq. 1);
        #: None: that cylinder's force as measured
        self.friction: tuple[CylinderFriction | None, CylinderFriction | None] = (None, None)
        self._cycle = None  # (balances, measured cylinder forces, joint rates) of the last estimate: friction_sample's

    def update(self, inputs: MachineInputs, payload: float = 0.0) -> Estimate:
        """Advance one period with the cycle's newest machine values (a joint or the pressures absent: predicted
        only).

        ``payload`` (kg) is the soil mass assumed in the bucket for the tip-force solve (the
        statics has two equations, so tip force and payload cannot both be unknown).
        """
        self.joints.step(inputs.joints)
        self.pressures.step(inputs.pressures)
        return self.estimate(payload)

    def estimate(self, payload: float = 0.0) -> Estimate:
        """The estimate from the filters' current state."""
        m = self.model
        s, theta1, theta2 = self.joints.value
        rates = self.joints.rate
        p = self.pressures.value
        try:  # a filtered pose may overshoot a cylinder stop slightly: no stroke check here
            bal = statics.balance(m, theta1, theta2, kinematics.linkage(m, theta1, theta2, check=False))
            measured = loads = statics.cylinder_forces(m, *p)
            if self.friction != (None, None):
                v = cylinder_rates(bal, rates[1], rates[2])
                loads = tuple(f if law is None else f - law.force(vi) for f, law, vi in zip(measured, self.friction, v))
            force = statics.tip_force_at(m, bal, *loads, payload=payload)
        except ValueError:
            self.statics_errors += 1
            self._cycle = None  # no friction sample of a cycle whose statics failed
            if self._last is None:
                raise
            return self._last
        self._cycle = (bal, measured, rates)
        hanging = statics.payload_at(bal, force.F_lift, force.F_tilt)
        self._last = Estimate(
            joints=(s, theta1, theta2), joint_rates=rates, pose=kinematics.forward(m, s, theta1, theta2),
            tip_rates=kinematics.tip_rates(m, theta1, theta2, *rates), pressures=p,
            F_T=float(force.F_T), F_N=float(force.F_N), F_H1=force.F_H1, F_H2=force.F_H2,
            payload_hanging=float(hanging.mass), force_conditioning=abs(float(force.sin_HEA)),
            ready=all(self.joints.initialised) and all(self.pressures.initialised),
        )
        return self._last

    def friction_sample(self, payload: float) -> tuple[tuple[float, float], tuple[float, float]] | None:
        """The last estimate's cylinder extension rates (m/s, lift and tilt; wlctl.machine.friction eq. 2) and each
        cylinder's measured force less the statics' with no soil force and ``payload`` (kg): the friction and offset
        where no soil touches the bucket (eq. 3), for the loop's free-motion cycles.  None when the last cycle's
        statics failed (its estimate is the one before) or that solve has no moment arm."""
        if self._cycle is None:
            return None
        bal, measured, rates = self._cycle
        try:
            free = statics.cylinder_forces_at(bal, 0.0, 0.0, payload)
        except ValueError:
            return None
        v = cylinder_rates(bal, rates[1], rates[2])
        return (float(v[0]), float(v[1])), (float(measured[0] - free[0]), float(measured[1] - free[1]))
