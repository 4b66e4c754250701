"""MJCF of the benchmark scene, generated from :class:`~csdw_core.sim.config.SimConfig`.

The scene is written here (not loaded from a fixed file) because the config's
geometry knobs (socket clearance, seat depth, package size) shape the model.
``python -m csdw_core.sim.mjcf TASK`` prints the MJCF of one task.

Robot: two 6-DoF arms facing each other across a table (left base at
``x = -0.4``, right base at ``x = +0.4`` rotated by 180 degrees), joints
``waist`` (z), ``shoulder`` (y), ``elbow`` (y), ``forearm_roll`` (x),
``wrist_angle`` (y), ``wrist_rotate`` (x), links 0.30 / 0.30 / 0.06 m, and a
parallel gripper of two slide fingers. Arm links have no collision geoms
(primitive finger pads and objects collide; that keeps contacts few and the
model fast). Each joint is driven by a position actuator ``tau = K (q* - q) -
D qdot`` clipped to the torque limit: joint-space impedance with finite
stiffness, damping and torque limits; link gravity is compensated.

Collision classes (contype/conaffinity bits): environment 1, objects 2,
finger pads 4. Objects touch everything; pads touch only objects; the
environment touches only objects.

Insertion tasks add a *carriage*: a body on a slide joint along the socket
axis (frame origin at the mouth, +x = insertion direction) with joint
friction (frictionloss), damping and a hard stop at the seat. On engagement a
weld ties the plug to the carriage, which makes the engagement prismatic. A
position actuator on the slide with force range ``[-F, 0]`` is the latch
detent: it resists with at most ``F`` past the detent point.
"""

from __future__ import annotations

import math

from csdw_core.sim.config import ARM_JOINTS, SimConfig

ENV_BITS = 'contype="1" conaffinity="2"'
OBJ_BITS = 'contype="2" conaffinity="7"'
PAD_BITS = 'contype="4" conaffinity="2"'
NO_COLL = 'contype="0" conaffinity="0"'

ARM_BASES = {"left": ((-0.4, 0.0, 0.0), 0.0), "right": ((0.4, 0.0, 0.0), math.pi)}
"""Base position and yaw (rad) of each arm."""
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
"""Joint limits (rad), waist to wrist_rotate."""
JOINT_AXES = ("0 0 1", "0 1 0", "0 1 0", "1 0 0", "0 1 0", "1 0 0")
PAD_HALF = (0.012, 0.004, 0.011)
"""Finger pad half sizes (m) along the hand's approach, closing and third axis."""
HAND_TO_PAD = 0.075
"""Distance (m) from the wrist_rotate joint to the pad centres (the grasp point)."""

PLUG_HALF = (0.05, 0.012, 0.012)
"""Cable plug half sizes (m): +x is the plug axis, the tip at +x."""
CONN_A_HALF = (0.035, 0.02, 0.02)
"""Connector half A (housing, left hand) outer half sizes; mouth on its +x face."""
CONN_B_HALF = (0.045, 0.01, 0.01)
"""Connector half B (male, right hand) half sizes; tip on its -x face."""
SOCKET_POS = (0.17, 0.1, 0.06)
"""Socket mouth centre (m); its axis (insertion direction) is world +x."""
TRAY_POS = (0.2, 0.12, 0.0)
"""Tray centre on the table (m)."""
TRAY_INNER_HALF = (0.12, 0.1)
"""Tray inner half extents (m) in x and y."""
TRAY_WALL_HEIGHT = 0.04
"""Tray wall height (m) above the table."""
TRAY_FLOOR = 0.005
"""Tray floor top height (m)."""


def _f(*xs: float) -> str:
    return " ".join(f"{x:.6g}" for x in xs)


def _arm(side: str, cfg: SimConfig) -> str:
    p = f"{side}_"
    (bx, by, bz), yaw = ARM_BASES[side]
    r = JOINT_RANGES
    ax = JOINT_AXES
    g = cfg.gripper
    gc = ' gravcomp="1"' if cfg.arm.gravity_compensation else ""
    agc = ' actuatorgravcomp="true"' if cfg.arm.gravity_compensation else ""
    arm_arm = f'armature="{cfg.arm.armature:.6g}" damping="0"'
    half_open = g.max_opening / 2
    px, py, pz = PAD_HALF

    def jnt(i: int) -> str:
        return (
            f'<joint name="{p}{ARM_JOINTS[i]}" type="hinge" axis="{ax[i]}" '
            f'range="{_f(*r[i])}" {arm_arm}{agc}/>'
        )

    fingers = ""
    for k, sign in (("a", 1), ("b", -1)):
        fingers += f"""
                <body name="{p}finger_{k}" pos="{_f(HAND_TO_PAD - 0.01, 0, 0)}"{gc}>
                  <joint name="{p}finger_{k}" type="slide" axis="0 {sign} 0" range="0 {half_open:.6g}" damping="0.5" armature="0.01"{agc}/>
                  <geom name="{p}pad_{k}" type="box" pos="{_f(0.01, sign * py, 0)}" size="{_f(px, py, pz)}" mass="0.04" {PAD_BITS} friction="1.5 0.02 0.001" rgba="0.2 0.2 0.2 1"/>
                  <geom type="box" pos="{_f(-0.03, sign * (py + 0.004), 0)}" size="{_f(0.03, 0.003, 0.008)}" {NO_COLL} mass="0.02" rgba="0.3 0.3 0.3 1"/>
                </body>"""

    color = "0.85 0.45 0.2 1" if side == "left" else "0.25 0.45 0.85 1"
    return f"""
    <body name="{p}base" pos="{_f(bx, by, bz)}" euler="0 0 {yaw:.12g}">
      <geom type="cylinder" size="0.06 0.025" pos="0 0 0.025" {NO_COLL} rgba="0.2 0.2 0.2 1"/>
      <body name="{p}waist_link" pos="0 0 0.05"{gc}>
        {jnt(0)}
        <geom type="cylinder" size="0.045 0.035" pos="0 0 0.035" {NO_COLL} mass="0.6" rgba="{color}"/>
        <body name="{p}shoulder_link" pos="0 0 0.07"{gc}>
          {jnt(1)}
          <geom type="capsule" fromto="0 0 0 0 0 0.3" size="0.03" {NO_COLL} mass="0.8" rgba="{color}"/>
          <body name="{p}elbow_link" pos="0 0 0.3"{gc}>
            {jnt(2)}
            <geom type="capsule" fromto="0 0 0 0.15 0 0" size="0.026" {NO_COLL} mass="0.35" rgba="{color}"/>
            <body name="{p}forearm_link" pos="0.15 0 0"{gc}>
              {jnt(3)}
              <geom type="capsule" fromto="0 0 0 0.15 0 0" size="0.024" {NO_COLL} mass="0.3" rgba="{color}"/>
              <body name="{p}wrist_link" pos="0.15 0 0"{gc}>
                {jnt(4)}
                <geom type="capsule" fromto="0 0 0 0.06 0 0" size="0.022" {NO_COLL} mass="0.15" rgba="{color}"/>
                <body name="{p}hand" pos="0.06 0 0"{gc}>
                  {jnt(5)}
                  <geom type="box" pos="0.02 0 0" size="0.02 0.045 0.015" {NO_COLL} mass="0.2" rgba="0.3 0.3 0.3 1"/>
                  <site name="{p}grasp" pos="{_f(HAND_TO_PAD, 0, 0)}" size="0.004" rgba="1 0 0 0.5"/>{fingers}
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>"""


def _arm_actuators(side: str, cfg: SimConfig) -> str:
    p = f"{side}_"
    a = cfg.arm
    out = []
    for i, name in enumerate(ARM_JOINTS):
        lo, hi = JOINT_RANGES[i]
        out.append(
            f'<position name="{p}{name}" joint="{p}{name}" kp="{a.stiffness[i]:.6g}" '
            f'kv="{a.damping[i]:.6g}" forcerange="{_f(-a.torque_limit[i], a.torque_limit[i])}" '
            f'forcelimited="true" ctrlrange="{_f(lo, hi)}" ctrllimited="true"/>'
        )
    g = cfg.gripper
    for k in ("a", "b"):
        out.append(
            f'<position name="{p}finger_{k}" joint="{p}finger_{k}" kp="{g.stiffness:.6g}" '
            f'kv="{g.damping:.6g}" forcerange="{_f(-g.force_limit, g.force_limit)}" '
            f'forcelimited="true" ctrlrange="0 {g.max_opening / 2:.6g}" ctrllimited="true"/>'
        )
    return "\n    ".join(out)


def _walls(name: str, depth: float, hole_half: float, wall: float, back: bool) -> str:
    """Box walls of a square hole along +x from x = 0 (mouth) to ``depth``, in the parent frame."""
    h, w, d2 = hole_half, wall, depth / 2
    geoms = [
        (f"{name}_top", (d2, 0, h + w), (d2, h + 2 * w, w)),
        (f"{name}_bot", (d2, 0, -h - w), (d2, h + 2 * w, w)),
        (f"{name}_l", (d2, h + w, 0), (d2, w, h)),
        (f"{name}_r", (d2, -h - w, 0), (d2, w, h)),
    ]
    if back:
        geoms.append((f"{name}_back", (depth + w, 0, 0), (w, h + 2 * w, h + 2 * w)))
    return "\n".join(
        f'<geom name="{n}" type="box" pos="{_f(*pos)}" size="{_f(*size)}" {{bits}} rgba="0.5 0.5 0.55 1"/>'
        for n, pos, size in geoms
    )


def _carriage(name: str, ins, euler: str = "0 0 0") -> str:
    return f"""
      <body name="{name}_carriage" pos="0 0 0" euler="{euler}">
        <joint name="{name}_slide" type="slide" axis="1 0 0" range="-0.01 {ins.seat_depth:.6g}"
               frictionloss="{ins.friction:.6g}" damping="{ins.damping:.6g}" armature="0.3"
               solreflimit="0.004 1" solimplimit="0.95 0.99 0.001"/>
        <geom type="sphere" size="0.003" {NO_COLL} mass="0.05" rgba="0 1 0 0.3"/>
      </body>"""


def _detent(name: str, ins) -> str:
    return (
        f'<position name="{name}_detent" joint="{name}_slide" kp="{ins.detent_stiffness:.6g}" '
        f'kv="20" forcerange="{_f(-ins.latch_force, 0)}" forcelimited="true" '
        f'ctrlrange="-1 1" ctrllimited="true"/>'
    )


def _welds(objects: list[str]) -> str:
    out = []
    for side in ("left", "right"):
        for obj in objects:
            out.append(
                f'<weld name="{side}_holds_{obj}" body1="{side}_hand" body2="{obj}" active="false" '
                f'solref="0.006 1" solimp="0.95 0.99 0.001"/>'
            )
    return "\n    ".join(out)


def _cable(cfg: SimConfig) -> tuple[str, str, str]:
    ins = cfg.cable
    hx, hy, hz = PLUG_HALF
    hole = hy + ins.clearance  # anything that enters the hole is within the capture tolerance
    depth = ins.seat_depth + 0.004
    sx, sy, sz = SOCKET_POS
    walls = _walls("socket", depth, hole, 0.008, back=True).replace("{bits}", ENV_BITS)
    bottom = hole + 2 * 0.008
    stand = max(0.001, (sz - bottom) / 2)
    mu = cfg.object_friction
    body = f"""
    <body name="socket" pos="{_f(sx, sy, sz)}">
      {walls}
      <geom type="box" pos="{_f(depth / 2, 0, -(bottom + stand))}" size="{_f(depth / 2 + 0.008, 0.02, stand)}" {NO_COLL} rgba="0.4 0.4 0.45 1"/>
      <site name="socket_mouth" pos="0 0 0" size="0.003"/>{_carriage("socket", ins)}
    </body>
    <body name="plug" pos="-0.2 0.1 {hz:.6g}">
      <freejoint name="plug"/>
      <geom name="plug" type="box" size="{_f(hx, hy, hz)}" mass="0.04" {OBJ_BITS} friction="{mu:.6g} 0.01 0.001" rgba="0.9 0.8 0.1 1"/>
      <geom type="box" pos="{_f(hx - 0.004, 0, 0)}" size="{_f(0.004, hy * 0.6, hz * 0.6)}" {NO_COLL} mass="0.001" rgba="0.8 0.6 0.1 1"/>
      <geom type="capsule" fromto="{_f(-hx, 0, 0, -hx - 0.08, 0, 0)}" size="0.005" {NO_COLL} mass="0.001" rgba="0.1 0.1 0.1 1"/>
      <site name="plug_tip" pos="{_f(hx, 0, 0)}" size="0.003"/>
      <site name="plug_grasp_left" pos="-0.03 0 0" size="0.003"/>
      <site name="plug_grasp_right" pos="0.005 0 0" size="0.003"/>
    </body>"""
    equality = _welds(["plug"]) + (
        '\n    <weld name="socket_engage" body1="socket_carriage" body2="plug" active="false" '
        'solref="0.006 1" solimp="0.95 0.99 0.001"/>'
    )
    return body, equality, _detent("socket", ins)


def _connector(cfg: SimConfig) -> tuple[str, str, str]:
    ins = cfg.connector
    ax, ay, az = CONN_A_HALF
    bx, by, bz = CONN_B_HALF
    mu = cfg.object_friction
    hole = by + ins.clearance
    wall = min(ay, az) - hole
    if wall <= 0.002:
        raise ValueError("connector clearance too large for the housing")
    cav = ins.seat_depth + 0.004
    # housing frame: mouth at +ax on x; walls run from the mouth inward (-x): build in a child
    # frame rotated by 180 degrees about z so its +x is the insertion direction.
    walls = _walls("conn_a", cav, hole, wall / 2, back=False).replace(
        "{bits}", f'{OBJ_BITS} friction="{mu:.6g} 0.01 0.001"'
    )
    back_len = 2 * ax - cav
    body = f"""
    <body name="conn_a" pos="-0.2 -0.05 {az:.6g}">
      <freejoint name="conn_a"/>
      <geom name="conn_a_back" type="box" pos="{_f(-ax + back_len / 2, 0, 0)}" size="{_f(back_len / 2, ay, az)}" mass="0.03" {OBJ_BITS} friction="{mu:.6g} 0.01 0.001" rgba="0.2 0.7 0.3 1"/>
      <body name="conn_a_mouth" pos="{_f(ax, 0, 0)}" euler="0 0 3.14159265">
        <inertial pos="{_f(cav / 2, 0, 0)}" mass="0.02" diaginertia="1e-5 1e-5 1e-5"/>
        {walls}
        <site name="conn_a_mouth" pos="0 0 0" size="0.003"/>{_carriage("conn_a", ins)}
      </body>
      <site name="conn_a_grasp_left" pos="-0.012 0 0" size="0.003"/>
      <site name="conn_a_grasp_right" pos="-0.012 0 0" size="0.003"/>
    </body>
    <body name="conn_b" pos="0.2 -0.05 {bz:.6g}">
      <freejoint name="conn_b"/>
      <geom name="conn_b" type="box" size="{_f(bx, by, bz)}" mass="0.03" {OBJ_BITS} friction="{mu:.6g} 0.01 0.001" rgba="0.8 0.3 0.6 1"/>
      <site name="conn_b_tip" pos="{_f(-bx, 0, 0)}" size="0.003"/>
      <site name="conn_b_grasp_left" pos="0.018 0 0" size="0.003"/>
      <site name="conn_b_grasp_right" pos="0.018 0 0" size="0.003"/>
    </body>"""
    equality = _welds(["conn_a", "conn_b"]) + (
        '\n    <weld name="conn_a_engage" body1="conn_a_carriage" body2="conn_b" active="false" '
        'solref="0.006 1" solimp="0.95 0.99 0.001"/>'
    )
    return body, equality, _detent("conn_a", ins)


def _package(cfg: SimConfig) -> tuple[str, str, str]:
    pk = cfg.package
    hx, hy, hz = pk.segment_half_size
    mu = cfg.object_friction
    gap = 0.004
    tx, ty, _ = TRAY_POS
    ix, iy = TRAY_INNER_HALF
    wt = 0.006
    wh = TRAY_WALL_HEIGHT / 2
    tray = f"""
    <body name="tray" pos="{_f(tx, ty, 0)}">
      <geom name="tray_floor" type="box" pos="0 0 {TRAY_FLOOR / 2:.6g}" size="{_f(ix + wt, iy + wt, TRAY_FLOOR / 2)}" {ENV_BITS} rgba="0.6 0.5 0.4 1"/>
      <geom name="tray_w1" type="box" pos="{_f(ix + wt / 2, 0, wh)}" size="{_f(wt / 2, iy + wt, wh)}" {ENV_BITS} rgba="0.6 0.5 0.4 1"/>
      <geom name="tray_w2" type="box" pos="{_f(-ix - wt / 2, 0, wh)}" size="{_f(wt / 2, iy + wt, wh)}" {ENV_BITS} rgba="0.6 0.5 0.4 1"/>
      <geom name="tray_w3" type="box" pos="{_f(0, iy + wt / 2, wh)}" size="{_f(ix + wt, wt / 2, wh)}" {ENV_BITS} rgba="0.6 0.5 0.4 1"/>
      <geom name="tray_w4" type="box" pos="{_f(0, -iy - wt / 2, wh)}" size="{_f(ix + wt, wt / 2, wh)}" {ENV_BITS} rgba="0.6 0.5 0.4 1"/>
    </body>"""

    def seg(i: int) -> str:
        return (
            f'<geom name="pkg_{i}" type="box" size="{_f(hx, hy, hz)}" mass="{pk.segment_mass:.6g}" '
            f'{OBJ_BITS} friction="{mu:.6g} 0.01 0.001" rgba="0.75 0.6 0.4 1"/>'
            f'<site name="pkg_{i}_grasp_left" pos="0 0 0" size="0.003"/>'
            f'<site name="pkg_{i}_grasp_right" pos="0 0 0" size="0.003"/>'
        )

    hinge = (
        f'type="hinge" pos="{_f(-hx - gap / 2, 0, 0)}" stiffness="{pk.bend_stiffness:.6g}" '
        f'damping="{pk.bend_damping:.6g}" range="-1.2 1.2" armature="0.0005"'
    )
    body = f"""{tray}
    <body name="pkg_0" pos="-0.2 0.05 {hz:.6g}">
      <freejoint name="pkg_0"/>
      {seg(0)}
      <body name="pkg_1" pos="{_f(2 * hx + gap, 0, 0)}">
        <joint name="pkg_bend_1" axis="0 1 0" {hinge}/>
        <joint name="pkg_twist_1" axis="1 0 0" {hinge}/>
        {seg(1)}
        <body name="pkg_2" pos="{_f(2 * hx + gap, 0, 0)}">
          <joint name="pkg_bend_2" axis="0 1 0" {hinge}/>
          <joint name="pkg_twist_2" axis="1 0 0" {hinge}/>
          {seg(2)}
        </body>
      </body>
    </body>"""
    return body, _welds(["pkg_0", "pkg_1", "pkg_2"]), ""


TASK_BUILDERS = {
    "cable_insertion": _cable,
    "connector_mating": _connector,
    "package_transfer": _package,
}


def scene_xml(task: str, cfg: SimConfig) -> str:
    """The MJCF of ``task`` under ``cfg``."""
    objects, equality, task_actuators = TASK_BUILDERS[task](cfg)
    dt = 1.0 / cfg.physics_hz
    return f"""<mujoco model="csdw_{task}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{dt:.9g}" integrator="implicitfast" cone="pyramidal" impratio="1">
    <flag warmstart="enable"/>
  </option>
  <size memory="4M"/>
  <visual><global offwidth="640" offheight="480"/><quality shadowsize="1024"/></visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.82 0.82 0.8" rgb2="0.76 0.76 0.74" width="256" height="256"/>
    <material name="table" texture="grid" texrepeat="6 6"/>
  </asset>
  <default><geom solref="0.006 1" solimp="0.9 0.95 0.001"/></default>
  <worldbody>
    <light pos="0 -0.4 1.2" dir="0 0.3 -1" diffuse="0.8 0.8 0.8"/>
    <camera name="top" pos="0 -0.55 0.75" xyaxes="1 0 0 0 0.8 0.6" fovy="60"/>
    <geom name="table" type="plane" size="0.8 0.6 0.01" material="table" {ENV_BITS} friction="0.8 0.01 0.001"/>
    {_arm("left", cfg)}
    {_arm("right", cfg)}
    {objects}
  </worldbody>
  <equality>
    {equality}
  </equality>
  <actuator>
    {_arm_actuators("left", cfg)}
    {_arm_actuators("right", cfg)}
    {task_actuators}
  </actuator>
</mujoco>
"""


if __name__ == "__main__":  # pragma: no cover
    import sys

    print(scene_xml(sys.argv[1] if len(sys.argv) > 1 else "cable_insertion", SimConfig()))
