"""The insertion mechanism shared by the insertion tasks: stage detectors, carriage and latch.

Frames: the socket frame has its origin at the mouth centre and +x along the
insertion direction; ``depth`` is the engaged plug's travel along that axis
(the carriage's slide position).

* **capture** (:func:`captured`): the plug tip lies within ``clearance`` of the
  socket axis, axially within ``[-capture_window / 2, capture_window]`` of the
  mouth, and the plug axis is within ``capture_tilt_deg`` of the socket axis.
  Capture switches the engagement on (a prismatic constraint along the axis).
* **alignment**: engaged at some time, i.e. partial engagement in a pose that
  permits further motion along the axis only.
* **detent yielded** (:func:`detent_yielded`): ``depth > x_L + detent_width``,
  which the detent (force saturating at ``F``) allows only under an axial push
  above ``F``.
* **full_insertion** (:func:`seated`): ``depth >= x_S - seat_tolerance`` after
  the detent yielded; the latch then holds the part (seated and latched).

Model (in the task's ``scene.xml``): a *carriage*, a body on the slide joint
``<socket>_slide`` along the socket axis with joint friction (frictionloss),
damping and a hard stop at the seat; the weld ``<socket>_engage`` that ties the
plug to the carriage on engagement, which makes the engagement prismatic; and
the position actuator ``<socket>_detent`` with force range ``[-F, 0]``, the
latch detent: it resists with at most ``F`` past the detent point.
"""

from __future__ import annotations

import math
from typing import ClassVar

import mujoco
import numpy as np

from csdw_core.sim.config import InsertionConfig, SimConfig
from csdw_core.sim.env import rel_pose
from csdw_core.sim.scene import SIDES, mjcf_float, mjcf_floats, set_position_gains
from csdw_core.sim.task_base import SimEnv, SimTask


def captured(tip_local: np.ndarray, axis_local: np.ndarray, ins: InsertionConfig) -> bool:
    """Whether an aligned plug tip engages the socket.

    Args:
        tip_local: ``(3,)`` plug tip position in the socket (mouth) frame.
        axis_local: ``(3,)`` plug axis (unit, tip direction) in the socket frame.
        ins: the engagement tolerances.
    """
    tip = np.asarray(tip_local, dtype=float)
    axis = np.asarray(axis_local, dtype=float)
    if tip.shape != (3,) or axis.shape != (3,):
        raise ValueError(f"tip_local and axis_local must be (3,), got {tip.shape} and {axis.shape}")
    norm = float(np.linalg.norm(axis))
    if not norm > 0:
        raise ValueError("axis_local must be a non-zero vector")
    lateral = math.hypot(tip[1], tip[2])
    cos_tilt = axis[0] / norm
    return bool(
        lateral <= ins.clearance
        and -0.5 * ins.capture_window <= tip[0] <= ins.capture_window
        and cos_tilt >= math.cos(math.radians(ins.capture_tilt_deg))
    )


def detent_yielded(depth: float, ins: InsertionConfig) -> bool:
    """Whether the engaged plug has been pushed through the latch detent."""
    return bool(depth > ins.detent_depth + ins.detent_width)


def seated(depth: float, ins: InsertionConfig) -> bool:
    """Whether the engaged plug reached the seat ``x_S`` (within ``seat_tolerance``)."""
    return bool(depth >= ins.seat_depth - ins.seat_tolerance)


def configure_hole_walls(
    spec: mujoco.MjSpec, name: str, depth: float, hole_half: float, wall: float, back: bool
) -> None:
    """Box walls ``<name>_top/_bot/_l/_r[/_back]`` of a square hole along +x from the mouth.

    The hole (half width ``hole_half``) runs from ``x = 0`` (mouth) to ``depth``
    in the parent body's frame; walls are ``wall`` thick (half thickness here).
    """
    h, w, d2 = hole_half, wall, depth / 2
    geoms = [
        ("top", (d2, 0, h + w), (d2, h + 2 * w, w)),
        ("bot", (d2, 0, -h - w), (d2, h + 2 * w, w)),
        ("l", (d2, h + w, 0), (d2, w, h)),
        ("r", (d2, -h - w, 0), (d2, w, h)),
    ]
    if back:
        geoms.append(("back", (depth + w, 0, 0), (w, h + 2 * w, h + 2 * w)))
    for part, pos, size in geoms:
        geom = spec.geom(f"{name}_{part}")
        geom.pos = mjcf_floats(*pos)
        geom.size = mjcf_floats(*size)


def configure_carriage(spec: mujoco.MjSpec, name: str, ins: InsertionConfig) -> None:
    """The slide joint ``<name>_slide`` and the detent actuator ``<name>_detent`` under ``ins``."""
    slide = spec.joint(f"{name}_slide")
    slide.range = [-0.01, mjcf_float(ins.seat_depth)]
    slide.frictionloss = mjcf_float(ins.friction)
    slide.damping[0] = mjcf_float(ins.damping)
    detent = spec.actuator(f"{name}_detent")
    set_position_gains(detent, ins.detent_stiffness, 20.0)
    detent.forcerange = [mjcf_float(-ins.latch_force), 0.0]


class InsertionTask(SimTask):
    """A task whose last stages are an insertion: ``alignment`` then ``full_insertion``.

    Class attributes to set: ``config_field`` (the :class:`SimConfig` field of the
    engagement, e.g. ``"cable"``), ``socket`` (prefix of ``<socket>_slide``,
    ``_detent``, ``_engage``), ``mouth_site``, ``plug`` (the inserted body),
    ``tip_site``, ``plug_axis`` (tip direction in the plug's frame) and
    ``push_sides`` (the arms whose stiffness acts along the axis, in series).
    """

    config_field: ClassVar[str]
    socket: ClassVar[str]
    mouth_site: ClassVar[str]
    plug: ClassVar[str]
    tip_site: ClassVar[str]
    plug_axis: ClassVar[tuple[float, float, float]]
    push_sides: ClassVar[tuple[str, ...]] = SIDES

    yielded: bool = False
    """The engaged part has been pushed through the detent (not yet latched)."""

    @classmethod
    def insertion_config(cls, cfg: SimConfig) -> InsertionConfig:
        """The engagement config of this task in ``cfg``."""
        return getattr(cfg, cls.config_field)

    def bind(self, env: SimEnv) -> None:
        super().bind(env)
        m = env.model
        jid = env.model_id(mujoco.mjtObj.mjOBJ_JOINT, f"{self.socket}_slide")
        self.mouth = env.model_id(mujoco.mjtObj.mjOBJ_SITE, self.mouth_site)
        self.slide_jid = jid
        self.slide_qadr = int(m.jnt_qposadr[jid])
        self.slide_dof = int(m.jnt_dofadr[jid])
        self.detent_act = env.model_id(mujoco.mjtObj.mjOBJ_ACTUATOR, f"{self.socket}_detent")
        self.engage_eq = env.model_id(mujoco.mjtObj.mjOBJ_EQUALITY, f"{self.socket}_engage")
        self.plug_body = env.model_id(mujoco.mjtObj.mjOBJ_BODY, self.plug)
        self.tip = env.model_id(mujoco.mjtObj.mjOBJ_SITE, self.tip_site)
        self.axis_local = np.array(self.plug_axis)
        self.ins_cfg = self.insertion_config(env.config)
        self._slide_range0 = m.jnt_range[jid].copy()

    def reset(self) -> None:
        env = self.env
        env.model.jnt_range[self.slide_jid] = self._slide_range0
        env.data.ctrl[self.detent_act] = self.ins_cfg.detent_depth
        self.engaged = self.yielded = self.latched = False

    def constrained(self) -> bool:
        return self.engaged and not self.latched

    def update_stages(self, stages: dict[str, bool]) -> None:
        stages["alignment"] = stages["alignment"] or self.engaged
        stages["full_insertion"] = stages["full_insertion"] or self.latched

    # -------------------------------------------------------------- probes

    def tip_in_mouth(self) -> tuple[np.ndarray, np.ndarray]:
        """Plug tip position and plug axis in the socket (mouth) frame: ``(3,), (3,)``."""
        d = self.env.data
        pm = d.site_xpos[self.mouth]
        rm = d.site_xmat[self.mouth].reshape(3, 3)
        tip = rm.T @ (d.site_xpos[self.tip] - pm)
        axis = rm.T @ (d.xmat[self.plug_body].reshape(3, 3) @ self.axis_local)
        return tip, axis

    def depth(self) -> float:
        """Engaged plug depth along the socket axis (m); NaN when not engaged."""
        if not self.engaged:
            return float("nan")
        return float(self.env.data.qpos[self.slide_qadr])

    def axial_stiffness(self, sides: tuple[str, ...] | None = None) -> float:
        """Arm stiffness ``K_ax`` (N/m) mapped onto the insertion axis at the current pose.

        ``1 / sum_arms a^T J K^-1 J^T a`` with ``J`` the translational Jacobian
        of the arm's grasp point, ``K`` the diagonal joint stiffness and ``a``
        the socket axis; arms holding the two halves act in series
        (``push_sides`` by default).
        """
        env = self.env
        m, d = env.model, env.data
        mujoco.mj_forward(m, d)
        a = d.site_xmat[self.mouth].reshape(3, 3)[:, 0]
        k = np.asarray(env.config.arm.joint_stiffness)
        sides = sides or self.push_sides
        jp = np.zeros((3, m.nv))
        compliance = 0.0
        for side in sides:
            mujoco.mj_jacSite(m, d, jp, None, env.grasp_site[side])
            jac = jp[:, env.arm_dof[side]]
            compliance += float(a @ jac @ np.diag(1.0 / k) @ jac.T @ a)
        return 1.0 / compliance

    # ------------------------------------------------------------- physics

    def on_sample(self) -> None:
        env = self.env
        m, d, c = env.model, env.data, self.ins_cfg
        if not self.engaged:
            tip, axis = self.tip_in_mouth()
            if captured(tip, axis, c):
                d.qpos[self.slide_qadr] = float(np.clip(tip[0], -0.01, c.seat_depth))
                d.qvel[self.slide_dof] = 0.0
                mujoco.mj_kinematics(m, d)
                carriage = m.jnt_bodyid[self.slide_jid]
                pos, quat = rel_pose(d, carriage, self.plug_body)
                m.eq_data[self.engage_eq, 0:3] = 0.0
                m.eq_data[self.engage_eq, 3:6] = pos
                m.eq_data[self.engage_eq, 6:10] = quat
                d.eq_active[self.engage_eq] = 1
                self.engaged = True
            return
        depth = float(d.qpos[self.slide_qadr])
        if self.latched:
            return
        if not self.yielded and detent_yielded(depth, c):
            self.yielded = True
            d.ctrl[self.detent_act] = 1.0  # force range [-F, 0] clips the pull to 0: off
        if self.yielded and seated(depth, c):
            self.latched = True
            m.jnt_range[self.slide_jid] = (c.seat_depth - 0.002, c.seat_depth)
            return
        if self.yielded and depth < c.detent_depth - 0.001:
            self.yielded = False
            d.ctrl[self.detent_act] = c.detent_depth
        if depth < -0.008:
            d.eq_active[self.engage_eq] = 0
            self.engaged = False
