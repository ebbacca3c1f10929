"""The simulated loader's truth: machine state, tip contact with the pile, truth soil force, payload, metering.

:class:`SimulatedLoader` is the plant: ``step(dt, command)`` advances the joints through the
actuator dynamics (:mod:`.actuators`), then evaluates at the new instant

* the tip pose and velocity by the shared machine model (:func:`wlctl.machine.kinematics.forward`,
  :func:`~wlctl.machine.kinematics.tip_rates`);
* the contact with the pile (:class:`wlctl.soil.surface.Pile`): depth d = (h(x_b) − z_b)⁺, the local
  slope α at the tip, the contact length L_t along the bucket's effective-blade chord to where it
  leaves the surface (:meth:`Pile.contact_length`, marched on the height map), the rake ρ = ρ₀ − Φ
  (the chord of the drawn bucket, :attr:`LoaderModel.drawn_chord`, not the controller's ρ₀ and blade length);
  all against the surface **the dig started on** (the pile is cut only when the dig ends);
* the truth soil force (:func:`wlctl.sim.truth_soil.truth_forces`, McKyes wedge + inertia + Bekker
  edge) at the tip speed |v| and the surcharge W_load = g·m_p, with the soil parameters of the
  current dig (re-sampled at every dig start by :meth:`TruthSoil.sample_dig` from the seeded rng);
* the payload: during a dig the region the tip swept below the dig's start surface enters the
  bucket (a working copy of the pile is cut segment by segment and the removed area goes to the
  :class:`~wlctl.sim.pile.PayloadTracker`, capacity spill included); out of the pile the tracker's
  spill rule applies, and tilting the bucket below ``dump_tilt`` empties it;
* the hydraulics (:func:`wlctl.sim.sensors.hydraulics`: inverse statics plus cylinder friction);
* the metering (:class:`DigRecord`), by the trapezoidal rule over the steps of the dig.

A dig starts at the first instant with d > 0; it ends when the tip is ``exit_clearance`` above the
start surface or has been out of contact for ``exit_time``.  Then the pile is cut along the dig's tip
path (:meth:`Pile.cut`, from the last instant before the tip entered to the exit), so each dig
meets the surface the last one left.

Metering per dig (and totals over the run, :attr:`SimulatedLoader.totals`):

* ``hydraulic_energy_J`` = Σ over the lift and tilt cylinder groups of ∫ (F·ℓ̇)⁺ dt, F the cylinder
  force of the truth pressures (statics + friction) and ℓ̇ the extension rate, i.e. ∫ p·Q dt of
  the head side minus the rod side, positive part (a lowered load is not recovered);
* ``excavation_energy_J`` = ∫ P_r dt with the power of eq. (18) as :mod:`wlctl.planning.energy`
  defines it, P_r = (F^T + F_B sinΦ)·v_T + (F^N + F_B cosΦ)·v_N = −F_soil·v + F_B·ż_b, but with the
  **truth** soil forces (``planning.energy.energy`` itself evaluates the FEE, so it is not called);
* ``soil_work_J`` = ∫ −F_soil·v dt, the soil part alone; ``drive_energy_J`` = ∫ (−F_soil,x·ṡ)⁺ dt,
  what the drivetrain spends pushing against the soil (rolling resistance not modelled);
* ``payload_kg`` in the bucket at the dig's end, ``removed_kg`` (all that entered), ``spilled_kg``
  (over the capacity, during the dig), and J/kg = excavation (or hydraulic) energy / payload.

Deterministic for a seed: one ``numpy.random.default_rng(seed)`` is spawned into the soil stream
(one draw per dig) and the sensor stream (biases once, noise per :meth:`measure`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from .. import config
from ..config import ConfigError
from ..machine import kinematics
from ..machine.model import LoaderModel, load_loader
from ..soil.forces import RHO_MIN
from ..soil.params import G
from .actuators import ActuatorSettings, Actuators, ActuatorState, AxisSettings, RateCommand
from ..soil.surface import Pile
from .pile import PayloadTracker
from .sensors import FrictionSettings, Hydraulics, SensorSettings, Sensors, hydraulics
from .truth_soil import TruthSoil, load_truth_soil, truth_forces



# --------------------------------------------------------------------------- settings (configs/sim.toml)


@dataclass(frozen=True)
class SimSettings:
    """Every simulator constant of ``configs/sim.toml`` (SI; the keys there name the units)."""

    seed: int
    soil: str
    start: tuple[float, float, float]  # s (m), θ1, θ2 (rad)
    actuators: ActuatorSettings
    sensors: SensorSettings
    per_dig_variability: bool
    exit_clearance: float  # m
    exit_time: float  # s
    dump_tilt: float  # rad
    capacity_m3: float
    level_tilt: float  # rad
    spill_rate: float  # 1/s
    pile_x_min: float  # m
    pile_x_max: float
    pile_dx: float
    slope_span: float  # m
    node: dict = field(default_factory=dict)  # the raw [node] table (wlctl.sim.node.NodeSettings reads it)


def sim_config_path(path: str | Path | None = None) -> Path:
    return Path(path) if path is not None else config.config_dir() / "sim.toml"


#: The top level of ``configs/sim.toml``: the two keys and the tables (``[node]`` is read by ``wlctl.sim.node``).
_TOP = {"seed": config.WHOLE, "soil": config.TEXT, **dict.fromkeys(
    ("start", "actuators", "friction", "sensors", "soil_variability", "dig", "payload", "pile"), config.TABLE),
    "node": config.Key("table", required=False)}
#: The keys of ``[sensors]``, in the order of SensorSettings' fields.
_SENSOR_KEYS = ("pressure_noise_Pa", "pressure_bias_std_Pa", "angle_noise_rad", "angle_bias_std_rad",
                "rate_noise_rad_per_s", "rate_bias_std_rad_per_s", "distance_noise_m", "speed_noise_m_per_s",
                "speed_bias_std_m_per_s")


def _numbers(doc: dict, path: Path, table: str, keys) -> dict[str, float]:
    """``[table]``, whose keys are exactly ``keys``, every one a number."""
    return config.read_table(doc, path, table, dict.fromkeys(keys, config.NUMBER))


def _axis(doc: dict, path: Path, name: str, unit: str) -> AxisSettings:
    table = f"actuators.{name}"
    v = _numbers(doc, path, table, ("time_constant_s", f"rate_limit_{unit}_per_s", f"accel_limit_{unit}_per_s2",
                                    f"deadband_{unit}_per_s"))
    with config.checked(path, table):
        return AxisSettings(*v.values())


def _friction(doc: dict, path: Path, name: str) -> FrictionSettings:
    table = f"friction.{name}"
    v = _numbers(doc, path, table, ("coulomb_N", "viscous_N_s_per_m", "smoothing_speed_m_per_s"))
    with config.checked(path, table):
        return FrictionSettings(*v.values())


def load_settings(path: str | Path | None = None) -> SimSettings:
    """Read and validate ``configs/sim.toml`` (or ``path``); :class:`ConfigError` names the key."""
    path = sim_config_path(path)
    doc = config.load_toml(path)
    top = config.read_table(doc, path, "", _TOP)
    start = _numbers(doc, path, "start", ("travel_distance_m", "boom_angle_rad", "bucket_angle_rad"))
    sens = _numbers(doc, path, "sensors", _SENSOR_KEYS)
    var = config.read_table(doc, path, "soil_variability", {"per_dig": config.FLAG})
    dig = _numbers(doc, path, "dig", ("exit_clearance_m", "exit_time_s", "dump_tilt_rad"))
    pay = _numbers(doc, path, "payload", ("capacity_m3", "level_tilt_rad", "spill_rate_per_s"))
    pile = _numbers(doc, path, "pile", ("x_min_m", "x_max_m", "dx_m", "slope_span_m"))
    friction = _friction(doc, path, "lift"), _friction(doc, path, "tilt")
    with config.checked(path, "sensors"):
        sensors = SensorSettings(*sens.values(), lift_friction=friction[0], tilt_friction=friction[1])
    for key, value in (("[dig] exit_clearance_m", dig["exit_clearance_m"]), ("[dig] exit_time_s", dig["exit_time_s"]),
                       ("[payload] capacity_m3", pay["capacity_m3"]), ("[pile] dx_m", pile["dx_m"]),
                       ("[pile] slope_span_m", pile["slope_span_m"])):
        if not value > 0:
            raise ConfigError(f"{path}: {key} must be > 0, got {value!r}")
    if not pay["spill_rate_per_s"] >= 0:
        raise ConfigError(f"{path}: [payload] spill_rate_per_s must be >= 0")
    if not pile["x_max_m"] > pile["x_min_m"]:
        raise ConfigError(f"{path}: [pile] x_max_m must exceed x_min_m")
    return SimSettings(
        seed=top["seed"], soil=top["soil"], start=tuple(start.values()),
        actuators=ActuatorSettings(_axis(doc, path, "travel", "m"), _axis(doc, path, "boom", "rad"),
                                   _axis(doc, path, "bucket", "rad")),
        sensors=sensors, per_dig_variability=var["per_dig"], exit_clearance=dig["exit_clearance_m"],
        exit_time=dig["exit_time_s"], dump_tilt=dig["dump_tilt_rad"], capacity_m3=pay["capacity_m3"],
        level_tilt=pay["level_tilt_rad"], spill_rate=pay["spill_rate_per_s"], pile_x_min=pile["x_min_m"],
        pile_x_max=pile["x_max_m"], pile_dx=pile["dx_m"], slope_span=pile["slope_span_m"], node=top.get("node", {}),
    )


# --------------------------------------------------------------------------- contact geometry on the height map


# --------------------------------------------------------------------------- truth snapshot and metering


@dataclass(frozen=True)
class PlantTruth:
    """The simulated machine at one instant (SI; pose in the pile frame, forces per docs/model.md)."""

    t: float  # s
    joints: tuple[float, float, float]  # s (m), θ1, θ2 (rad)
    joint_rates: tuple[float, float, float]  # m/s, rad/s, rad/s
    pose: tuple[float, float, float]  # x_b, z_b (m), Φ (rad)
    tip_velocity: tuple[float, float, float]  # ẋ_b, ż_b (m/s), Φ̇ (rad/s)
    depth: float  # m, below the dig's start surface
    contact_length: float  # m
    rake: float  # rad, ρ = ρ₀ − Φ
    slope: float  # rad, local surface slope at the tip
    speed: float  # m/s, |tip velocity|
    F_T: float  # N, truth soil force (positive resisting)
    F_N: float  # N
    moment: float  # N·m, the soil's moment on the bucket about the tip, counter-clockwise positive (SoilContact's:
    #   on the DEM plant without the held grains' weight's; 0 on the analytic truth)
    payload: float  # kg in the bucket
    hydraulics: Hydraulics
    in_dig: bool
    dig_index: int  # index of the current (or last) dig, −1 before the first
    boom_limited: bool
    bucket_limited: bool

    @property
    def W_load(self) -> float:
        return G * self.payload


@dataclass
class DigRecord:
    """Metering of one dig (module docstring); energies in J, masses in kg, times in s."""

    index: int
    t_start: float
    soil: dict  # the truth parameters of this dig (TruthParams.as_dict)
    t_end: float | None = None
    hydraulic_energy_J: float = 0.0
    lift_energy_J: float = 0.0
    tilt_energy_J: float = 0.0
    excavation_energy_J: float = 0.0
    soil_work_J: float = 0.0
    drive_energy_J: float = 0.0
    removed_area_m2: float = 0.0  # cut from the pile (equals the sum of the in-dig increments)
    removed_kg: float = 0.0
    spilled_kg: float = 0.0
    payload_kg: float = 0.0
    peak_F_T: float = 0.0
    peak_F_N: float = 0.0
    max_depth_m: float = 0.0
    contact_spikes: int = 0  # DEM plant: engine steps whose contact force was beyond the physical cap (clipped)
    fast_grain_steps: int = 0  # DEM plant: grains faster than their cap, summed over the plant steps
    world_contact_s: float = 0.0  # DEM plant: time the bucket overlapped the static world (no force there)
    path_x: list = field(default_factory=list)  # tip path (m) the pile was cut along
    path_z: list = field(default_factory=list)

    @property
    def done(self) -> bool:
        return self.t_end is not None

    @property
    def energy_per_kg(self) -> float:
        """Excavation energy per kilogram of payload, J/kg (inf without payload)."""
        return self.excavation_energy_J / self.payload_kg if self.payload_kg > 0 else math.inf

    @property
    def hydraulic_energy_per_kg(self) -> float:
        return self.hydraulic_energy_J / self.payload_kg if self.payload_kg > 0 else math.inf

    def as_json(self) -> dict:
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in ("path_x", "path_z")}
        for key in ("energy_per_kg", "hydraulic_energy_per_kg"):
            value = getattr(self, key)
            out[key] = value if math.isfinite(value) else None
        return out


@dataclass
class Totals:
    """Metering over the whole run (J, kg)."""

    hydraulic_energy_J: float = 0.0
    excavation_energy_J: float = 0.0
    soil_work_J: float = 0.0
    drive_energy_J: float = 0.0
    dumped_kg: float = 0.0
    spilled_kg: float = 0.0


@dataclass(frozen=True)
class _Power:
    lift: float
    tilt: float
    excavation: float
    soil: float
    drive: float


# --------------------------------------------------------------------------- the plant


@dataclass(frozen=True)
class SoilContact:
    """What the soil side of a plant gives at one instant (SI; forces per docs/model.md, positive resisting)."""

    depth: float  # m, below the dig's start surface
    contact_length: float  # m
    rake: float  # rad, ρ = ρ₀ − Φ
    slope: float  # rad, local surface slope at the tip
    F_T: float  # N
    F_N: float  # N
    moment: float = 0.0  # N·m, the soil's moment on the bucket about the tip (counter-clockwise positive)


class LoaderPlant:
    """The machine side of a simulated loader, whatever its soil: actuators, kinematics, hydraulics, sensors,
    metering.  A subclass supplies the soil (the analytic truth: :class:`SimulatedLoader`; a granular pile:
    :class:`wlctl.sim.dem.DemLoader`): :meth:`_soil` (contact and tip force at the new instant, with its dig
    bookkeeping), :attr:`payload_mass` and :meth:`empty_bucket`, and calls :meth:`_begin` at the end of its
    ``__init__``."""

    def __init__(self, model: LoaderModel | None, settings: SimSettings | None, seed: int | None):
        self.model = model if model is not None else load_loader()
        self._rho0, self._blade_length = self.model.drawn_chord  # rad, m: the drawn bucket's blade (the truth's)
        self.settings = settings if settings is not None else load_settings()
        s = self.settings
        self.seed = s.seed if seed is None else int(seed)
        soil_rng, sensor_rng = np.random.default_rng(self.seed).spawn(2)
        self._soil_rng = soil_rng
        self.sensors = Sensors(s.sensors, sensor_rng)
        self.actuators = Actuators(self.model, s.actuators, *s.start)
        self.t = 0.0
        self.digs: list[DigRecord] = []
        self.totals = Totals()
        self._dig: DigRecord | None = None

    def _begin(self) -> None:
        self._truth, self._power = self._evaluate(self.actuators.state, 0.0)

    # ---- public

    @property
    def truth(self) -> PlantTruth:
        return self._truth

    @property
    def current_dig(self) -> DigRecord | None:
        return self._dig

    @property
    def payload_mass(self) -> float:
        """The payload in the bucket, kg."""
        raise NotImplementedError

    def step(self, dt: float, command: RateCommand) -> PlantTruth:
        """Advance the physics dt seconds under the commanded rates; returns the new truth."""
        state = self.actuators.step(dt, command)
        self.t += dt
        prev_power = self._power
        self._truth, self._power = self._evaluate(state, dt)
        self._meter(dt, prev_power, self._power)
        return self._truth

    def measure(self) -> dict[str, dict[str, float]]:
        """Sensor values (SI, DBC ranges) of the three machine messages at the current truth."""
        tr = self._truth
        return self.sensors.measure(tr.joints, tr.joint_rates, tr.hydraulics.pressures)

    def empty_bucket(self) -> float:
        """Dump the payload (kg) at once, e.g. between scripted digs."""
        raise NotImplementedError

    # ---- internals

    def _soil(self, pose: tuple[float, float, float], velocity: tuple[float, float, float], dt: float) -> SoilContact:
        """The soil at the new instant: tip ``pose`` (x_b, z_b m, Φ rad) and ``velocity`` (ẋ_b, ż_b m/s, Φ̇ rad/s),
        reached after ``dt`` s; opens and closes the digs (:attr:`_dig`, :attr:`digs`) and moves the payload."""
        raise NotImplementedError

    def _contact_with(self, pile: Pile, x_b: float, z_b: float, Phi: float) -> tuple[float, float, float, float]:
        """(d, L_t, ρ, α) of the tip (x_b, z_b, Φ) against ``pile`` (module docstring), m and rad."""
        d = float(pile.depth(x_b, z_b))
        rho = self._rho0 - Phi
        slope = float(pile.local_slope(x_b, self.settings.slope_span))
        l_t = pile.contact_length(x_b, z_b, rho, self._blade_length) if d > 0 else 0.0
        return d, l_t, rho, slope

    def _evaluate(self, state: ActuatorState, dt: float) -> tuple[PlantTruth, _Power]:
        m, s = self.model, self.settings
        x_b, z_b, Phi = kinematics.forward(m, *state.joints)
        x_dot, z_dot, Phi_dot = kinematics.tip_rates(m, state.theta1, state.theta2, *state.rates)
        speed = math.hypot(x_dot, z_dot)
        c = self._soil((x_b, z_b, Phi), (x_dot, z_dot, Phi_dot), dt)
        F_T, F_N = c.F_T, c.F_N
        payload = self.payload_mass
        cos, sin = math.cos(Phi), math.sin(Phi)
        fx, fz = -F_T * cos + F_N * sin, -F_T * sin - F_N * cos  # F_soil = −F^T·T − F^N·N
        hyd = hydraulics(m, state.theta1, state.theta2, state.theta1_dot, state.theta2_dot, F_T, F_N,
                         payload, s.sensors.lift_friction, s.sensors.tilt_friction, moment=c.moment)
        soil_power = -(fx * x_dot + fz * z_dot + c.moment * Phi_dot)
        p_lift, p_tilt = hyd.power
        power = _Power(lift=max(p_lift, 0.0), tilt=max(p_tilt, 0.0), excavation=soil_power + m.bucket_weight * z_dot,
                       soil=soil_power, drive=max(-fx * state.s_dot, 0.0))
        truth = PlantTruth(
            t=self.t, joints=state.joints, joint_rates=state.rates, pose=(x_b, z_b, Phi),
            tip_velocity=(x_dot, z_dot, Phi_dot), depth=c.depth, contact_length=c.contact_length, rake=c.rake,
            slope=c.slope, speed=speed, F_T=F_T, F_N=F_N, moment=c.moment, payload=payload, hydraulics=hyd,
            in_dig=self._dig is not None, dig_index=len(self.digs) - 1, boom_limited=state.boom_limited,
            bucket_limited=state.bucket_limited)
        return truth, power

    def _meter(self, dt: float, p0: _Power, p1: _Power) -> None:
        lift, tilt = 0.5 * (p0.lift + p1.lift) * dt, 0.5 * (p0.tilt + p1.tilt) * dt
        exc, soil, drive = (0.5 * (getattr(p0, k) + getattr(p1, k)) * dt for k in ("excavation", "soil", "drive"))
        t = self.totals
        t.hydraulic_energy_J += lift + tilt
        t.excavation_energy_J += exc
        t.soil_work_J += soil
        t.drive_energy_J += drive
        # the step belongs to the dig that was open at its end, or that closed at its end
        dig = self._dig if self._dig is not None else (self.digs[-1] if self.digs and self.digs[-1].t_end == self.t
                                                       else None)
        if dig is not None:
            dig.lift_energy_J += lift
            dig.tilt_energy_J += tilt
            dig.hydraulic_energy_J += lift + tilt
            dig.excavation_energy_J += exc
            dig.soil_work_J += soil
            dig.drive_energy_J += drive


class SimulatedLoader(LoaderPlant):
    """The simulated machine on the analytic truth soil (module docstring); ``step(dt, command)`` advances it,
    :meth:`measure` samples the sensors.

    ``soil`` is a :class:`TruthSoil` or the name/path of a truth soil file (default: the settings').
    ``pile`` defaults to the linear pile at the soil's slope on the settings' grid.
    """

    def __init__(self, model: LoaderModel | None = None, settings: SimSettings | None = None,
                 soil: TruthSoil | str | Path | None = None, seed: int | None = None, pile: Pile | None = None):
        super().__init__(model, settings, seed)
        s = self.settings
        self.soil = soil if isinstance(soil, TruthSoil) else load_truth_soil(soil if soil is not None else s.soil)
        self.pile = pile if pile is not None else Pile(alpha=self.soil.env.alpha, x_min=s.pile_x_min,
                                                       x_max=s.pile_x_max, dx=s.pile_dx)
        self.payload = PayloadTracker(gamma=self.soil.params.gamma, w=self.model.width, capacity_m3=s.capacity_m3,
                                      level_tilt_rad=s.level_tilt, spill_rate_per_s=s.spill_rate)
        self.dig_soil: TruthSoil = self.soil  # the soil of the current (or last) dig
        self._work: Pile | None = None  # the pile cut so far in the current dig
        self._out_of_contact = 0.0  # s, time out of contact during the current dig
        self._prev_pose: tuple[float, float] | None = None
        self._begin()

    @property
    def payload_mass(self) -> float:
        return self.payload.mass

    def empty_bucket(self) -> float:
        mass = self.payload.empty()
        self.totals.dumped_kg += mass
        return mass

    def _contact(self, x_b: float, z_b: float, Phi: float):
        """(d, L_t, ρ, α) against the pile the current dig started on."""
        return self._contact_with(self.pile, x_b, z_b, Phi)


    def _start_dig(self, x_b: float, z_b: float) -> None:
        s = self.settings
        self.dig_soil = self.soil.sample_dig(self._soil_rng) if s.per_dig_variability else self.soil
        self.payload.gamma = self.dig_soil.params.gamma
        self._dig = DigRecord(index=len(self.digs), t_start=self.t, soil=self.dig_soil.params.as_dict())
        self.digs.append(self._dig)
        self._work = self.pile.copy()
        self._out_of_contact = 0.0
        px, pz = self._prev_pose if self._prev_pose is not None else (x_b, z_b)
        self._dig.path_x.append(px)
        self._dig.path_z.append(pz)

    def _end_dig(self) -> None:
        dig = self._dig
        area = self.pile.cut(np.array(dig.path_x), np.array(dig.path_z))
        dig.removed_area_m2 = area
        dig.t_end = self.t
        dig.payload_kg = self.payload.mass
        self._dig = None
        self._work = None

    def _soil(self, pose, velocity, dt: float) -> SoilContact:
        m, s = self.model, self.settings
        x_b, z_b, Phi = pose
        speed = math.hypot(velocity[0], velocity[1])
        d, l_t, rho, slope = self._contact(x_b, z_b, Phi)

        if self._dig is None and d > 0:
            self._start_dig(x_b, z_b)
        dig = self._dig
        if dig is not None:
            dig.path_x.append(x_b)
            dig.path_z.append(z_b)
            area = self._work.cut(np.array(dig.path_x[-2:]), np.array(dig.path_z[-2:]))
            spilled = self.payload.add_area(area)
            dig.removed_kg += self.payload.gamma * self.payload.w * area
            dig.spilled_kg += spilled
            self.totals.spilled_kg += spilled
            dig.max_depth_m = max(dig.max_depth_m, d)
        self._prev_pose = (x_b, z_b)

        if d > 0:
            sample = {"d": d, "L_t": l_t, "rho": min(max(rho, RHO_MIN), math.pi - RHO_MIN), "alpha": slope,
                      "W_load": G * self.payload.mass}
            f = truth_forces(sample, speed, self.dig_soil.params, m.width, m.blade_thickness, self._rho0,
                             on_inadmissible="clamp")
            F_T, F_N = float(f.F_T), float(f.F_N)
        else:
            F_T = F_N = 0.0
        if dig is not None:
            dig.peak_F_T, dig.peak_F_N = max(dig.peak_F_T, F_T), max(dig.peak_F_N, F_N)

        lifted = d <= 0
        spilled = self.payload.step(dt, Phi, lifted)
        self.totals.spilled_kg += spilled
        if dig is not None:
            dig.spilled_kg += spilled
            self._out_of_contact = self._out_of_contact + dt if lifted else 0.0
            if (z_b - float(self.pile.height(x_b)) > s.exit_clearance) or self._out_of_contact >= s.exit_time:
                self._end_dig()
        elif Phi < s.dump_tilt and self.payload.mass > 0:
            self.totals.dumped_kg += self.payload.empty()
        return SoilContact(depth=d, contact_length=l_t, rake=rho, slope=slope, F_T=F_T, F_N=F_N)
