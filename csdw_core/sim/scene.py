"""The MuJoCo model of a task: the shared arena's MJCF plus the task's, then the config's knobs.

:func:`scene_spec` reads ``arena.xml`` (table, camera, the two arms and their
actuators) and the task's ``scene.xml``, appends the task's ``worldbody``,
``equality`` and ``actuator`` children to the arena's (the hand welds of the
task's graspables first, so equality ids are hand welds, then the task's own),
parses the result into a :class:`mujoco.MjSpec` and applies the
:class:`~csdw_core.sim.config.SimConfig` knobs to it: the robot's here
(:func:`configure_robot`), the task's in its ``configure_scene``. The XML files
hold the default config's values, so they load on their own in MuJoCo's viewer.
``python -m csdw_core.sim.scene TASK`` prints the configured MJCF of one task
(MuJoCo's writer rounds numbers for display; the env compiles the spec itself).

Knob values pass through :func:`mjcf_float` (6 significant digits): the model
is the one MuJoCo compiles from MJCF text written at that precision, as the
benchmark's scenes have always been.

Robot: two 6-DoF arms facing each other across a table (left base at
``x = -0.4``, right base at ``x = +0.4`` rotated by 180 degrees), joints
``waist`` (z), ``shoulder`` (y), ``elbow`` (y), ``forearm_roll`` (x),
``wrist_angle`` (y), ``wrist_rotate`` (x), links 0.30 / 0.30 / 0.06 m, and a
parallel gripper of two slide fingers. Arm links have no collision geoms
(primitive finger pads and objects collide; that keeps contacts few and the
model fast). Each joint is driven by a position actuator ``tau = K (q* - q) -
D qdot`` clipped to the torque limit: joint-space impedance with finite
stiffness, damping and torque limits; link gravity is compensated.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import TYPE_CHECKING

import mujoco

from csdw_core.errors import ConfigError
from csdw_core.sim.config import ARM_JOINTS, SimConfig

if TYPE_CHECKING:
    from csdw_core.sim.task_base import SimTask

ARENA_XML = Path(__file__).with_name("arena.xml")
"""The shared arena: table, light, top camera, both arms and their actuators."""

SIDES = ("left", "right")
"""The two arms, in ``agent_pos`` / action order."""
HOME_Q = (0.0, -0.1, 0.5, 0.0, math.pi / 2 - 0.4, 0.0)
"""Home joint configuration (rad): hand pointing down 0.25 m in front of the base."""
JOINT_RANGES = (
    (-2.6, 2.6),
    (-1.6, 1.6),
    (-1.6, 2.2),
    (-2.6, 2.6),
    (-1.8, 2.2),
    (-3.0, 3.0),
)
"""Joint limits (rad), waist to wrist_rotate (as written in ``arena.xml``)."""
ARM_LINKS = ("waist_link", "shoulder_link", "elbow_link", "forearm_link", "wrist_link", "hand")
"""The moving bodies of each arm, base to hand (each prefixed ``<side>_``)."""
HOLD_WELD = {"solref": "0.006 1", "solimp": "0.95 0.99 0.001"}
"""Constraint softness of the hand welds (grasps)."""


def mjcf_float(x: float, digits: int = 6) -> float:
    """``x`` as MJCF text of ``digits`` significant digits reads back (``float(f"{x:.6g}")``)."""
    return float(f"{x:.{digits}g}")


def mjcf_floats(*xs: float) -> list[float]:
    """:func:`mjcf_float` of each value."""
    return [mjcf_float(x) for x in xs]


def set_position_gains(act: mujoco.MjsActuator, kp: float, kv: float) -> None:
    """Gains of a ``<position>`` actuator: ``gain = kp``, ``bias = -kp q - kv qdot``."""
    kp, kv = mjcf_float(kp), mjcf_float(kv)
    act.gainprm[0] = kp
    act.biasprm[1] = -kp
    act.biasprm[2] = -kv


def configure_robot(spec: mujoco.MjSpec, cfg: SimConfig) -> None:
    """Apply the robot's knobs of ``cfg`` (timestep, joints, actuators) to a loaded arena."""
    spec.option.timestep = mjcf_float(1.0 / cfg.physics_hz, 9)
    gc = bool(cfg.arm.gravity_compensation)
    g, a = cfg.gripper, cfg.arm
    half_open = mjcf_float(g.max_opening / 2)
    for side in SIDES:
        for link in (*ARM_LINKS, "finger_a", "finger_b"):
            spec.body(f"{side}_{link}").gravcomp = 1.0 if gc else 0.0
        for i, name in enumerate(ARM_JOINTS):
            joint = spec.joint(f"{side}_{name}")
            joint.armature = mjcf_float(a.armature)
            joint.actgravcomp = gc
            act = spec.actuator(f"{side}_{name}")
            set_position_gains(act, a.joint_stiffness[i], a.joint_damping[i])
            act.forcerange = mjcf_floats(-a.torque_limit[i], a.torque_limit[i])
        for k in ("a", "b"):
            joint = spec.joint(f"{side}_finger_{k}")
            joint.range = [0.0, half_open]
            joint.actgravcomp = gc
            act = spec.actuator(f"{side}_finger_{k}")
            set_position_gains(act, g.stiffness, g.damping)
            act.forcerange = mjcf_floats(-g.force_limit, g.force_limit)
            act.ctrlrange = [0.0, half_open]


def _read_xml(path: Path) -> ET.Element:
    try:
        return ET.parse(path).getroot()
    except FileNotFoundError as exc:
        raise ConfigError("scene file not found", file=path) from exc
    except ET.ParseError as exc:
        raise ConfigError(f"invalid MJCF XML: {exc}", file=path) from exc


def merged_xml(task: SimTask) -> str:
    """The arena's MJCF with the task's scene merged in (default-config values)."""
    root = _read_xml(ARENA_XML)
    scene = _read_xml(task.scene_path)
    if scene.tag != "mujoco":
        raise ConfigError("the root element must be <mujoco>", file=task.scene_path)
    root.set("model", scene.get("model", f"csdw_{task.name}"))
    sections = {child.tag: child for child in root}
    welds = [
        ET.Element(
            "weld",
            {
                "name": f"{side}_holds_{obj}",
                "body1": f"{side}_hand",
                "body2": obj,
                "active": "false",
                **HOLD_WELD,
            },
        )
        for side in SIDES
        for obj in task.graspables
    ]
    if welds:
        scene_eq = scene.find("equality")
        if scene_eq is None:
            scene_eq = ET.SubElement(scene, "equality")
        for i, weld in enumerate(welds):
            scene_eq.insert(i, weld)
    for part in scene:
        if part.tag not in ("worldbody", "equality", "actuator", "asset", "contact", "sensor"):
            raise ConfigError(
                f"unsupported top-level element <{part.tag}> in a task scene", file=task.scene_path
            )
        target = sections.get(part.tag)
        if target is None:
            target = sections[part.tag] = ET.SubElement(root, part.tag)
        target.extend(list(part))
    return ET.tostring(root, encoding="unicode")


def scene_spec(task: SimTask, cfg: SimConfig) -> mujoco.MjSpec:
    """The configured :class:`mujoco.MjSpec` of ``task`` under ``cfg``."""
    try:
        spec = mujoco.MjSpec.from_string(merged_xml(task))
    except ValueError as exc:
        raise ConfigError(f"MuJoCo rejects the scene: {exc}", file=task.scene_path) from exc
    configure_robot(spec, cfg)
    task.configure_scene(spec, cfg)
    return spec


def build_model(task: SimTask, cfg: SimConfig) -> mujoco.MjModel:
    """The compiled model of ``task`` under ``cfg``."""
    spec = scene_spec(task, cfg)
    try:
        return spec.compile()
    except ValueError as exc:
        raise ConfigError(f"MuJoCo cannot compile the scene: {exc}", file=task.scene_path) from exc


if __name__ == "__main__":  # pragma: no cover
    import sys

    from csdw_core.sim.registry import get_task

    if len(sys.argv) != 2:
        sys.exit("usage: python -m csdw_core.sim.scene TASK")
    print(scene_spec(get_task(sys.argv[1]).make(), SimConfig()).to_xml())
