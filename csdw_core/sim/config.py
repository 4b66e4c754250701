"""Every knob of the MuJoCo benchmark in one pydantic config (:class:`SimConfig`).

Varying these is the benchmark's purpose (DESIGN.md section 5): joint stiffness
``K``, damping, torque limits and command latency set how the measured state
lags and deflects from the command; the latch force ``F``, the seat travel ``d``
past the latch point and the operator's overshoot ``c`` past the seat decide
whether a State-as-Action target (which pushes with about ``K_ax * d``) or the
operator's command (about ``K_ax * (d + c)``) can seat the part. ``K_ax`` is the
arm's stiffness mapped onto the insertion axis (see
:meth:`csdw_core.sim.tasks.insertion.InsertionTask.axial_stiffness`).

Load from YAML/JSON with ``csdw_core.io.configs.load_model(SimConfig, path)``
(``csdw simulate --controller FILE``).
"""

from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from csdw_core.sim_registry import BUILTIN_TASKS, registered

COMMAND_HZ = 30
"""Operator command rate: one ``env.step`` is one command period (1/30 s)."""
STATE_HZ = 100
"""Measured joint-state rate of the recorder."""

ARM_JOINTS = (
    "waist",
    "shoulder",
    "elbow",
    "forearm_roll",
    "wrist_angle",
    "wrist_rotate",
)
"""The six revolute joints of each arm, base to hand."""


class _Cfg(BaseModel):
    model_config = ConfigDict(use_attribute_docstrings=True, extra="forbid", frozen=True)


def _six(name: str, v: tuple[float, ...], positive: bool = True) -> tuple[float, ...]:
    if len(v) != 6:
        raise ValueError(f"{name} needs 6 values (one per arm joint {ARM_JOINTS}), got {len(v)}")
    if positive and any(not (x > 0 and math.isfinite(x)) for x in v):
        raise ValueError(f"{name} values must be finite and > 0, got {v}")
    return tuple(float(x) for x in v)


class ArmConfig(_Cfg):
    """Joint-space impedance of each arm: tau = K (q* - q) - D qdot, clipped to the torque limit."""

    stiffness: tuple[float, ...] = (60.0, 90.0, 70.0, 15.0, 15.0, 8.0)
    """Joint stiffness K per joint (N m / rad), waist to wrist_rotate."""
    damping: tuple[float, ...] = (6.0, 8.0, 6.0, 0.8, 0.8, 0.4)
    """Joint damping D per joint (N m s / rad)."""
    torque_limit: tuple[float, ...] = (12.0, 20.0, 15.0, 4.0, 4.0, 2.0)
    """Actuator torque limit per joint (N m); the impedance torque saturates here."""
    armature: float = Field(0.01, gt=0)
    """Reflected rotor inertia added to every arm joint (kg m^2)."""
    gravity_compensation: bool = True
    """Compensate link gravity in the joint torques (as arm controllers do)."""
    stiffness_scale: float = Field(1.0, ge=0.05, le=50.0)
    """Scale of the whole joint impedance (the mechanism sweep's knob): the controller uses
    ``stiffness * s`` and ``damping * sqrt(s)`` (same damping ratio); torque limits unchanged."""

    @field_validator("stiffness", "damping", "torque_limit")
    @classmethod
    def _check_six(cls, v, info):
        return _six(info.field_name, v)

    @property
    def joint_stiffness(self) -> tuple[float, ...]:
        """The stiffness the controller applies: ``stiffness * stiffness_scale`` (N m / rad)."""
        return tuple(k * self.stiffness_scale for k in self.stiffness)

    @property
    def joint_damping(self) -> tuple[float, ...]:
        """The damping the controller applies: ``damping * sqrt(stiffness_scale)`` (N m s / rad)."""
        root = math.sqrt(self.stiffness_scale)
        return tuple(d * root for d in self.damping)


class GripperConfig(_Cfg):
    """Parallel two-finger gripper: command in [0, 1] (1 = closed), state = opening in metres."""

    max_opening: float = Field(0.07, gt=0.02, le=0.12)
    """Finger opening (m) at command 0 (fully open)."""
    stiffness: float = Field(300.0, gt=0)
    """Finger position stiffness (N/m)."""
    damping: float = Field(8.0, ge=0)
    """Finger damping (N s/m)."""
    force_limit: float = Field(15.0, gt=0)
    """Squeeze force limit per finger (N)."""
    grasp_margin: float = Field(0.006, gt=0)
    """A hand holds an object once its opening is within this (m) of the object's width."""
    release_margin: float = Field(0.012, gt=0)
    """A held object is released once the opening exceeds its width by this (m)."""
    capture_radius: float = Field(0.025, gt=0)
    """Object grasp point must lie within this distance (m) of the hand's grasp point."""

    @model_validator(mode="after")
    def _margins(self):
        if self.release_margin <= self.grasp_margin:
            raise ValueError("release_margin must exceed grasp_margin (hysteresis)")
        return self


class InsertionConfig(_Cfg):
    """Plug/socket engagement: a prismatic constraint along the socket axis once aligned.

    Depth ``x`` along the socket axis from the mouth: engagement (alignment)
    at ``x >= 0``, the latch detent at ``x_L = detent_depth``, the seat at
    ``x_S = x_L + seat_travel`` (hard stop). The detent resists with up to
    ``latch_force`` until pushed through; at the seat the latch holds the part.
    """

    clearance: float = Field(0.003, gt=0, le=0.02)
    """Capture tolerance (m): lateral offset of the plug tip from the socket axis at the mouth."""
    capture_tilt_deg: float = Field(10.0, gt=0, le=45)
    """Capture tolerance (degrees) between the plug axis and the socket axis."""
    capture_window: float = Field(0.006, gt=0)
    """Axial window (m) around the mouth in which an aligned tip engages."""
    detent_depth: float = Field(0.012, gt=0)
    """Depth x_L (m) of the latch detent past the mouth."""
    seat_travel: float = Field(0.006, gt=0)
    """Travel d (m) from the detent to the seat: what a State target can ask for at most."""
    latch_force: float = Field(8.0, gt=0)
    """Latch threshold F (N): the detent yields only to an axial push above it."""
    detent_stiffness: float = Field(5000.0, gt=0)
    """Stiffness (N/m) of the detent before it yields (its force saturates at latch_force)."""
    detent_width: float = Field(0.003, gt=0)
    """Travel (m) past the detent point after which the detent has snapped over."""
    friction: float = Field(1.5, ge=0)
    """Coulomb friction (N) resisting axial motion once engaged (joint frictionloss)."""
    damping: float = Field(5.0, ge=0)
    """Viscous damping (N s/m) of axial motion once engaged."""
    seat_tolerance: float = Field(0.001, gt=0)
    """Seated when the depth is within this (m) of the seat."""
    overshoot: tuple[float, float] = (0.03, 0.04)
    """Operator command overshoot c (m) beyond the seat, drawn uniformly per demo (min, max)."""
    overshoot_step: float = Field(0.008, ge=0)
    """Extra overshoot (m) the operator adds each time the latch does not engage in time."""

    @field_validator("overshoot")
    @classmethod
    def _check_overshoot(cls, v):
        if not (0 <= v[0] <= v[1]):
            raise ValueError(f"overshoot must be (min, max) with 0 <= min <= max, got {v}")
        return v

    @property
    def seat_depth(self) -> float:
        """x_S = x_L + d (m)."""
        return self.detent_depth + self.seat_travel


class PackageConfig(_Cfg):
    """Deformable package: three boxes joined by two compliant hinges each (bend and twist)."""

    segment_half_size: tuple[float, float, float] = (0.025, 0.02, 0.015)
    """Half sizes (m) of each of the three segments (x along the package, y across, z up)."""
    segment_mass: float = Field(0.05, gt=0)
    """Mass of one segment (kg)."""
    bend_stiffness: float = Field(0.5, gt=0)
    """Stiffness of each soft hinge (N m / rad)."""
    bend_damping: float = Field(0.02, ge=0)
    """Damping of each soft hinge (N m s / rad)."""
    rest_speed: float = Field(0.05, gt=0)
    """Placed only when every segment moves slower than this (m/s)."""
    lift_clearance: float = Field(0.02, gt=0)
    """Picked up when the package's lowest point is this far (m) above the table."""


class OperatorConfig(_Cfg):
    """Human-like variability of the scripted teleoperator."""

    speed: tuple[float, float] = (0.18, 0.30)
    """End-effector cruise speed range (m/s) drawn per demo."""
    tremor_std: float = Field(0.0008, ge=0)
    """Hand tremor: std (m) of low-passed noise added to end-effector targets."""
    hesitation_prob: float = Field(0.3, ge=0, le=1)
    """Probability of a pause before each motion segment."""
    hesitation_s: tuple[float, float] = (0.1, 0.5)
    """Pause duration range (s)."""
    regrasp_prob: float = Field(0.15, ge=0, le=1)
    """Probability that a grasp is abandoned and redone (open, back off, re-approach)."""
    waypoint_jitter: float = Field(0.02, ge=0)
    """Random offset (m) of via-points and handover poses."""
    servo_gain: float = Field(0.3, gt=0, le=1)
    """Fraction of the observed alignment error corrected per command step."""
    segment_timeout_s: float = Field(4.0, gt=0)
    """A wait (grasp, release, engagement, latch) gives up after this long (s)."""


class SimConfig(_Cfg):
    """The simulator, controller and teleoperator knobs of the benchmark."""

    physics_hz: int = 600
    """Physics rate (Hz); a multiple of 300 so 30 Hz commands and 100 Hz states align."""
    latency_ms: float = Field(40.0, ge=0, le=500)
    """Command latency (ms): a command takes effect this long after it is issued."""
    arm: ArmConfig = ArmConfig()
    """Impedance controller of each arm."""
    gripper: GripperConfig = GripperConfig()
    """Gripper actuation and grasp detection."""
    cable: InsertionConfig = InsertionConfig()
    """Plug/socket engagement of cable insertion."""
    connector: InsertionConfig = InsertionConfig(latch_force=5.5, overshoot=(0.035, 0.045))
    """Connector-half engagement of connector mating (both arms in series: softer axis).

    Defaults sized from ``K_ax`` at the operator's insertion pose (about 350 N/m
    for the right arm alone on cable insertion, about 235 N/m for both arms in
    series here): ``K_ax d + friction < F < K_ax (d + c_min) - friction``.
    """
    package: PackageConfig = PackageConfig()
    """The deformable package of package transfer."""
    operator: OperatorConfig = OperatorConfig()
    """The scripted teleoperator."""
    object_friction: float = Field(1.0, gt=0)
    """Sliding friction coefficient of object contacts."""
    object_start_jitter: float = Field(0.03, ge=0, le=0.08)
    """Half-range (m) of the uniform random start position of each object."""
    object_yaw_jitter_deg: float = Field(15.0, ge=0, le=45)
    """Half-range (degrees) of the random start yaw of each object."""
    time_limit_s: dict[str, float] = {t.name: t.time_limit_s for t in BUILTIN_TASKS}
    """Episode time limit per task (s): ``truncated`` when reached."""
    contact_force_threshold: float = Field(2.0, gt=0)
    """Normal force (N) above which a held object's contact with the environment counts as
    ``constrained_contact`` (an object resting on the table while grasped does not)."""
    demo_tail_s: float = Field(0.5, ge=0)
    """Recorded time (s) after the operator finishes a demonstration."""

    @field_validator("physics_hz")
    @classmethod
    def _check_rate(cls, v):
        if v < 500 or v % 300:
            raise ValueError(f"physics_hz must be >= 500 and a multiple of 300, got {v}")
        return v

    @field_validator("time_limit_s")
    @classmethod
    def _check_limits(cls, v):
        from csdw_core.constants import TASKS

        known = registered()
        missing = [t for t in TASKS if t not in v]
        unknown = [t for t in v if t not in known]
        if missing or unknown:
            raise ValueError(
                f"time_limit_s needs exactly the tasks {TASKS}; missing {missing}, unknown {unknown}"
            )
        if any(not (x > 1) for x in v.values()):
            raise ValueError("time_limit_s values must be > 1 s")
        return v

    @property
    def substeps(self) -> int:
        """Physics steps per command period."""
        return self.physics_hz // COMMAND_HZ
