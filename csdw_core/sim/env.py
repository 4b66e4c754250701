"""The Gymnasium environments of the benchmark (one class, three tasks).

Timeline of one ``env.step`` (one command period, 1/30 s, ``n = physics_hz/30``
physics steps)::

    t            t + latency                 t + 1/30
    |--- a_t issued ---|--- a_t drives the joints ...|
    |  s  s  s  s  ... (100 Hz state samples, grasp/engagement/latch logic)
    obs_{t+1}, info (stages, phase) at the end of the period

Grasping: a weld between hand and object switches on when the (delayed) gripper
command is closed, the object's grasp point is within ``capture_radius`` of the
hand's and the finger opening has stopped on the object (within
``grasp_margin`` of its width); it switches off once the fingers open past
``release_margin``. Finger pads collide with objects, so a closed command on a
held object leaves the fingers at the object's width (a persistent unmet
request, as on a real gripper).

Insertion (cable insertion, connector mating): see :mod:`csdw_core.sim.mjcf`
(carriage, detent actuator) and :mod:`csdw_core.sim.stages` (definitions).

Version history: v0 (this version).
"""

from __future__ import annotations

import collections
import math
import os
from dataclasses import dataclass
from typing import ClassVar

import gymnasium as gym
import mujoco
import numpy as np

from csdw_core.constants import PHASES, TASK_STAGES, TASKS
from csdw_core.errors import ConfigError
from csdw_core.sim import mjcf, stages
from csdw_core.sim.config import ARM_JOINTS, COMMAND_HZ, STATE_HZ, SimConfig

SIDES = ("left", "right")
CHANNELS = tuple(f"{side}_{j}" for side in SIDES for j in (*ARM_JOINTS, "gripper"))
"""The 14 robot channels, in ``agent_pos`` / action order."""

OBJECTS = {
    "cable_insertion": ("plug", "socket"),
    "connector_mating": ("conn_a", "conn_b"),
    "package_transfer": ("pkg_0", "pkg_1", "pkg_2", "tray"),
}
"""Bodies whose poses make up ``environment_state`` (``[x, y, z, qw, qx, qy, qz]`` each)."""

GRASPABLES = {
    "cable_insertion": {"plug": 2 * mjcf.PLUG_HALF[1]},
    "connector_mating": {"conn_a": 2 * mjcf.CONN_A_HALF[1], "conn_b": 2 * mjcf.CONN_B_HALF[1]},
    "package_transfer": {f"pkg_{i}": None for i in range(3)},
}
"""Graspable bodies and their width across the fingers (m); package width from the config."""

TASK_TEXT = {
    "cable_insertion": "pick up the cable plug with the left arm, hand it to the right arm and insert it into the socket until it latches",
    "connector_mating": "pick up one connector half with each arm, align them and push them together until the latch engages",
    "package_transfer": "pick up the soft package with the left arm, hand it to the right arm and place it in the tray",
}
"""The task text of each task (LeRobot's ``task``)."""


@dataclass
class _Insertion:
    mouth_site: int
    slide_qadr: int
    slide_dof: int
    slide_jid: int
    detent_act: int
    engage_eq: int
    plug_body: int
    tip_site: int
    axis_local: np.ndarray  # plug axis (tip direction) in the plug body frame


def _quat_yaw(yaw: float) -> np.ndarray:
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def _rel_pose(d: mujoco.MjData, b1: int, b2: int) -> tuple[np.ndarray, np.ndarray]:
    """Pose of body ``b2`` in the frame of body ``b1`` (position, quaternion)."""
    r1 = d.xmat[b1].reshape(3, 3)
    pos = r1.T @ (d.xpos[b2] - d.xpos[b1])
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, (r1.T @ d.xmat[b2].reshape(3, 3)).ravel())
    return pos, quat


class CsdwSimEnv(gym.Env):
    """A bimanual MuJoCo task of the CSDW benchmark.

    Observation: ``{"agent_pos": (14,), "environment_state": (D_e,),
    ["pixels": {"top": (H, W, 3) uint8}]}``; action: ``(14,)`` joint position
    commands (arm joints in rad, gripper commands in [0, 1], 1 = closed).
    ``info["stages"]`` maps each stage of the task to whether it was reached so
    far, ``info["phase"]`` is the ground-truth phase code
    (``csdw_core.constants.PHASES``), ``info["is_success"]`` the final stage.
    ``terminated`` when the final stage is reached (unless
    ``terminate_on_success=False``), ``truncated`` at the task's time limit.

    Args:
        task: a short task name of ``csdw_core.constants.TASKS``.
        config: a :class:`SimConfig` (or a dict of its fields); default config if None.
        obs_type: ``"state"`` or ``"pixels_agent_pos"`` (adds the top camera).
        render_mode: None or ``"rgb_array"``.
        terminate_on_success: end the episode at the final stage.
        image_size: ``(H, W)`` of rendered images.
    """

    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"], "render_fps": COMMAND_HZ}

    def __init__(
        self,
        task: str = "cable_insertion",
        config: SimConfig | dict | None = None,
        obs_type: str = "state",
        render_mode: str | None = None,
        terminate_on_success: bool = True,
        image_size: tuple[int, int] = (240, 320),
    ) -> None:
        if task not in TASKS:
            raise ConfigError(f"unknown task {task!r}; expected one of {TASKS}", field="task")
        if obs_type not in ("state", "pixels_agent_pos"):
            raise ConfigError(
                f"obs_type must be 'state' or 'pixels_agent_pos', got {obs_type!r}",
                field="obs_type",
            )
        if render_mode not in (None, "rgb_array"):
            raise ConfigError(
                f"render_mode must be None or 'rgb_array', got {render_mode!r}", field="render_mode"
            )
        if isinstance(config, dict):
            from csdw_core.io.configs import load_model

            config = load_model(SimConfig, None, **config)
        self.task = task
        self.config = config or SimConfig()
        self.obs_type = obs_type
        self.render_mode = render_mode
        self.terminate_on_success = terminate_on_success
        self.image_size = tuple(image_size)
        self.stage_names = TASK_STAGES[task]
        self.model = mujoco.MjModel.from_xml_string(mjcf.scene_xml(task, self.config))
        self.data = mujoco.MjData(self.model)
        self._index()
        self._renderer = None
        self.record_samples = False
        self.state_samples: list[tuple[float, np.ndarray]] = []

        lo = np.zeros(14, dtype=np.float32)
        hi = np.ones(14, dtype=np.float32)
        for s in range(2):
            for j in range(6):
                lo[7 * s + j], hi[7 * s + j] = mjcf.JOINT_RANGES[j]
        self.action_space = gym.spaces.Box(lo, hi, dtype=np.float32)
        spaces = {
            "agent_pos": gym.spaces.Box(-np.inf, np.inf, (14,), dtype=np.float32),
            "environment_state": gym.spaces.Box(
                -np.inf, np.inf, (7 * len(OBJECTS[task]),), dtype=np.float32
            ),
        }
        if obs_type == "pixels_agent_pos":
            h, w = self.image_size
            spaces["pixels"] = gym.spaces.Dict(
                {"top": gym.spaces.Box(0, 255, (h, w, 3), dtype=np.uint8)}
            )
        self.observation_space = gym.spaces.Dict(spaces)
        self.time_limit = float(self.config.time_limit_s[task])

    # ------------------------------------------------------------------ indexing

    def _id(self, kind: mujoco.mjtObj, name: str) -> int:
        i = mujoco.mj_name2id(self.model, kind, name)
        if i < 0:
            raise KeyError(f"{name} not in the model")
        return i

    def _index(self) -> None:
        m, cfg = self.model, self.config
        J, B, S, A, E = (
            mujoco.mjtObj.mjOBJ_JOINT,
            mujoco.mjtObj.mjOBJ_BODY,
            mujoco.mjtObj.mjOBJ_SITE,
            mujoco.mjtObj.mjOBJ_ACTUATOR,
            mujoco.mjtObj.mjOBJ_EQUALITY,
        )
        self.arm_qadr = {}
        self.arm_dof = {}
        self.finger_qadr = {}
        self.finger_dof = {}
        self.hand_body = {}
        self.grasp_site = {}
        act_arm, act_finger = [], []
        for side in SIDES:
            jids = [self._id(J, f"{side}_{n}") for n in ARM_JOINTS]
            self.arm_qadr[side] = np.array([m.jnt_qposadr[j] for j in jids])
            self.arm_dof[side] = np.array([m.jnt_dofadr[j] for j in jids])
            fj = [self._id(J, f"{side}_finger_{k}") for k in "ab"]
            self.finger_qadr[side] = np.array([m.jnt_qposadr[j] for j in fj])
            self.finger_dof[side] = np.array([m.jnt_dofadr[j] for j in fj])
            self.hand_body[side] = self._id(B, f"{side}_hand")
            self.grasp_site[side] = self._id(S, f"{side}_grasp")
            act_arm.append([self._id(A, f"{side}_{n}") for n in ARM_JOINTS])
            act_finger.append([self._id(A, f"{side}_finger_{k}") for k in "ab"])
        self._act_arm = np.array(act_arm)  # (2, 6)
        self._act_finger = np.array(act_finger)  # (2, 2)
        self._n_robot_act = 16
        self.half_open = cfg.gripper.max_opening / 2
        self.obj_bodies = np.array([self._id(B, n) for n in OBJECTS[self.task]])
        widths = GRASPABLES[self.task]
        pkg_w = 2 * cfg.package.segment_half_size[1]
        self.graspables = []
        for name, width in widths.items():
            self.graspables.append(
                {
                    "name": name,
                    "body": self._id(B, name),
                    "root": int(m.body_rootid[self._id(B, name)]),
                    "width": pkg_w if width is None else width,
                    "site": {s: self._id(S, f"{name}_grasp_{s}") for s in SIDES},
                    "eq": {s: self._id(E, f"{s}_holds_{name}") for s in SIDES},
                }
            )
        # free joints of the objects, for randomised starts
        self.free_qadr = {}
        for n in ("plug", "conn_a", "conn_b", "pkg_0"):
            j = mujoco.mj_name2id(m, J, n)
            if j >= 0:
                self.free_qadr[n] = int(m.jnt_qposadr[j])
        # geom categories from their collision bits: 1 env, 2 object, 4 pad
        self.geom_cat = m.geom_contype.copy()
        self.geom_root = m.body_rootid[m.geom_bodyid].copy()
        self.pad_side = np.full(m.ngeom, -1)
        for si, side in enumerate(SIDES):
            for k in "ab":
                self.pad_side[self._id(mujoco.mjtObj.mjOBJ_GEOM, f"{side}_pad_{k}")] = si
        self.ins = None
        if self.task in ("cable_insertion", "connector_mating"):
            pre, plug, tip, axis = (
                ("socket", "plug", "plug_tip", (1.0, 0.0, 0.0))
                if self.task == "cable_insertion"
                else ("conn_a", "conn_b", "conn_b_tip", (-1.0, 0.0, 0.0))
            )
            jid = self._id(J, f"{pre}_slide")
            self.ins = _Insertion(
                mouth_site=self._id(S, "socket_mouth" if pre == "socket" else "conn_a_mouth"),
                slide_qadr=int(m.jnt_qposadr[jid]),
                slide_dof=int(m.jnt_dofadr[jid]),
                slide_jid=jid,
                detent_act=self._id(A, f"{pre}_detent"),
                engage_eq=self._id(E, f"{pre}_engage"),
                plug_body=self._id(B, plug),
                tip_site=self._id(S, tip),
                axis_local=np.array(axis),
            )
            self.ins_cfg = cfg.insertion(self.task)
            self._slide_range0 = m.jnt_range[jid].copy()
        if self.task == "package_transfer":
            self.pkg_geoms = np.array(
                [self._id(mujoco.mjtObj.mjOBJ_GEOM, f"pkg_{i}") for i in range(3)]
            )
            self.pkg_bodies = np.array([self._id(B, f"pkg_{i}") for i in range(3)])
        self.substeps = cfg.substeps
        self.sample_every = cfg.physics_hz // STATE_HZ
        self.latency_steps = round(cfg.latency_ms * cfg.physics_hz / 1000.0)
        self.home_q = np.array(mjcf.HOME_Q)

    # ----------------------------------------------------------------- gym API

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        m, d, cfg = self.model, self.data, self.config
        mujoco.mj_resetData(m, d)
        d.eq_active[:] = 0
        for side in SIDES:
            d.qpos[self.arm_qadr[side]] = self.home_q
        home_action = self.home_action()
        d.ctrl[: self._n_robot_act] = self._ctrl(home_action)
        if self.ins is not None:
            m.jnt_range[self.ins.slide_jid] = self._slide_range0
            d.ctrl[self.ins.detent_act] = self.ins_cfg.detent_depth
        self._place_objects()
        mujoco.mj_forward(m, d)
        mujoco.mj_step(m, d, int(0.1 * cfg.physics_hz))  # settle objects on the table
        d.time = 0.0
        self._n = 0
        self._queue: collections.deque = collections.deque()
        self._applied_grip = np.zeros(2)
        self.held: dict[str, int | None] = {"left": None, "right": None}
        self._hold_since = {"left": -1.0, "right": -1.0}
        self._last_release = -10.0
        self.engaged = self.yielded = self.latched = False
        self.stages = dict.fromkeys(self.stage_names, False)
        self._pkg_prev = None
        self.state_samples = []
        if self.record_samples:
            self.state_samples.append((0.0, self.agent_pos()))
        self._steps = 0
        obs = self._obs()
        return obs, self._info(self._phase())

    def step(self, action):
        a = np.asarray(action, dtype=np.float64).reshape(14)
        if not np.all(np.isfinite(a)):
            raise ValueError("action holds NaN or inf")
        a = np.clip(a, self.action_space.low, self.action_space.high)
        m, d = self.model, self.data
        self._queue.append((self._n + self.latency_steps, self._ctrl(a), a[[6, 13]]))
        end = self._n + self.substeps
        while self._n < end:
            while self._queue and self._queue[0][0] <= self._n:
                _, ctrl, grip = self._queue.popleft()
                d.ctrl[: self._n_robot_act] = ctrl
                self._applied_grip = grip
            nxt = min(end, (self._n // self.sample_every + 1) * self.sample_every)
            if self._queue:
                nxt = min(nxt, max(self._queue[0][0], self._n + 1))
            mujoco.mj_step(m, d, nxt - self._n)
            self._n = nxt
            if self._n % self.sample_every == 0:
                self._on_sample()
        self._steps += 1
        phase = self._phase()
        self._update_stages()
        obs = self._obs()
        info = self._info(phase)
        success = bool(self.stages[self.stage_names[-1]])
        terminated = success and self.terminate_on_success
        truncated = (not terminated) and self.data.time >= self.time_limit - 1e-9
        return obs, 0.0 if not success else 1.0, terminated, truncated, info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        return self._render_top()

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ------------------------------------------------------------------ helpers

    def home_action(self) -> np.ndarray:
        """The ``(14,)`` action holding both arms at home with open grippers."""
        a = np.zeros(14)
        a[0:6] = self.home_q
        a[7:13] = self.home_q
        return a

    def _ctrl(self, a: np.ndarray) -> np.ndarray:
        ctrl = np.empty(self._n_robot_act)
        for s in range(2):
            ctrl[self._act_arm[s]] = a[7 * s : 7 * s + 6]
            ctrl[self._act_finger[s]] = (1.0 - a[7 * s + 6]) * self.half_open
        return ctrl

    def agent_pos(self) -> np.ndarray:
        """Measured ``(14,)`` joint positions: arm joints (rad) and finger openings (m)."""
        q = self.data.qpos
        out = np.empty(14)
        for s, side in enumerate(SIDES):
            out[7 * s : 7 * s + 6] = q[self.arm_qadr[side]]
            out[7 * s + 6] = q[self.finger_qadr[side]].sum()
        return out

    def environment_state(self) -> np.ndarray:
        d = self.data
        return np.concatenate([np.concatenate([d.xpos[b], d.xquat[b]]) for b in self.obj_bodies])

    def _obs(self) -> dict:
        obs = {
            "agent_pos": self.agent_pos().astype(np.float32),
            "environment_state": self.environment_state().astype(np.float32),
        }
        if self.obs_type == "pixels_agent_pos":
            obs["pixels"] = {"top": self._render_top()}
        return obs

    def _render_top(self) -> np.ndarray:
        if self._renderer is None:
            os.environ.setdefault("MUJOCO_GL", "egl")
            try:
                h, w = self.image_size
                self._renderer = mujoco.Renderer(self.model, height=h, width=w)
            except Exception as exc:  # no GL context on this machine
                raise RuntimeError(
                    f"offscreen rendering failed ({exc}); pixels need MUJOCO_GL=egl with libEGL "
                    "(Debian: libegl1 libegl-mesa0)"
                ) from exc
        self._renderer.update_scene(self.data, camera="top")
        return self._renderer.render().copy()

    def _place_objects(self) -> None:
        rng, cfg, d = self.np_random, self.config, self.data
        j = cfg.object_start_jitter
        yj = math.radians(cfg.object_yaw_jitter_deg)

        def put(name: str, x: float, y: float, z: float) -> None:
            a = self.free_qadr[name]
            d.qpos[a : a + 3] = (x + rng.uniform(-j, j), y + rng.uniform(-j, j), z)
            d.qpos[a + 3 : a + 7] = _quat_yaw(rng.uniform(-yj, yj))

        if self.task == "cable_insertion":
            put("plug", -0.15, 0.08, mjcf.PLUG_HALF[2])
        elif self.task == "connector_mating":
            put("conn_a", -0.17, -0.08, mjcf.CONN_A_HALF[2])
            put("conn_b", 0.17, -0.08, mjcf.CONN_B_HALF[2])
        else:
            put("pkg_0", -0.22, 0.0, cfg.package.segment_half_size[2])

    # --------------------------------------------------------- physics events

    def _on_sample(self) -> None:
        if self.record_samples:
            self.state_samples.append((self._n / self.config.physics_hz, self.agent_pos()))
        self._grasp_logic()
        if self.ins is not None:
            self._insertion_logic()

    def _opening(self, side: str) -> float:
        return float(self.data.qpos[self.finger_qadr[side]].sum())

    def _grasp_logic(self) -> None:
        m, d, g = self.model, self.data, self.config.gripper
        for si, side in enumerate(SIDES):
            opening = self._opening(side)
            held = self.held[side]
            if held is None:
                if self._applied_grip[si] <= 0.5:
                    continue
                hand = d.site_xpos[self.grasp_site[side]]
                for k, obj in enumerate(self.graspables):
                    w = obj["width"]
                    if not (w - 0.004 < opening < w + g.grasp_margin):
                        continue
                    if np.linalg.norm(d.site_xpos[obj["site"][side]] - hand) > g.capture_radius:
                        continue
                    mujoco.mj_kinematics(m, d)
                    pos, quat = _rel_pose(d, self.hand_body[side], obj["body"])
                    eq = obj["eq"][side]
                    m.eq_data[eq, 0:3] = 0.0
                    m.eq_data[eq, 3:6] = pos
                    m.eq_data[eq, 6:10] = quat
                    d.eq_active[eq] = 1
                    self.held[side] = k
                    self._hold_since[side] = float(d.time)
                    break
            else:
                obj = self.graspables[held]
                if opening > obj["width"] + g.release_margin:
                    d.eq_active[obj["eq"][side]] = 0
                    self.held[side] = None
                    self._last_release = float(d.time)

    def tip_in_mouth(self) -> tuple[np.ndarray, np.ndarray]:
        """Plug tip position and plug axis in the socket (mouth) frame: ``(3,), (3,)``."""
        d, ins = self.data, self.ins
        pm = d.site_xpos[ins.mouth_site]
        rm = d.site_xmat[ins.mouth_site].reshape(3, 3)
        tip = rm.T @ (d.site_xpos[ins.tip_site] - pm)
        axis = rm.T @ (d.xmat[ins.plug_body].reshape(3, 3) @ ins.axis_local)
        return tip, axis

    def depth(self) -> float:
        """Engaged plug depth along the socket axis (m); NaN when not engaged."""
        if self.ins is None or not self.engaged:
            return float("nan")
        return float(self.data.qpos[self.ins.slide_qadr])

    def _insertion_logic(self) -> None:
        m, d, ins, c = self.model, self.data, self.ins, self.ins_cfg
        if not self.engaged:
            tip, axis = self.tip_in_mouth()
            if stages.captured(tip, axis, c):
                d.qpos[ins.slide_qadr] = float(np.clip(tip[0], -0.01, c.seat_depth))
                d.qvel[ins.slide_dof] = 0.0
                mujoco.mj_kinematics(m, d)
                carriage = m.jnt_bodyid[ins.slide_jid]
                pos, quat = _rel_pose(d, carriage, ins.plug_body)
                m.eq_data[ins.engage_eq, 0:3] = 0.0
                m.eq_data[ins.engage_eq, 3:6] = pos
                m.eq_data[ins.engage_eq, 6:10] = quat
                d.eq_active[ins.engage_eq] = 1
                self.engaged = True
            return
        depth = float(d.qpos[ins.slide_qadr])
        if self.latched:
            return
        if not self.yielded and stages.detent_yielded(depth, c):
            self.yielded = True
            d.ctrl[ins.detent_act] = 1.0  # force range [-F, 0] clips the pull to 0: off
        if self.yielded and stages.seated(depth, c):
            self.latched = True
            m.jnt_range[ins.slide_jid] = (c.seat_depth - 0.002, c.seat_depth)
            return
        if self.yielded and depth < c.detent_depth - 0.001:
            self.yielded = False
            d.ctrl[ins.detent_act] = c.detent_depth
        if depth < -0.008:
            d.eq_active[ins.engage_eq] = 0
            self.engaged = False

    def axial_stiffness(self, sides: tuple[str, ...] | None = None) -> float:
        """Arm stiffness ``K_ax`` (N/m) mapped onto the insertion axis at the current pose.

        ``1 / sum_arms a^T J K^-1 J^T a`` with ``J`` the translational Jacobian
        of the arm's grasp point, ``K`` the diagonal joint stiffness and ``a``
        the socket axis; arms holding the two halves act in series.
        """
        if self.ins is None:
            raise ValueError(f"{self.task} has no insertion axis")
        m, d = self.model, self.data
        mujoco.mj_forward(m, d)
        a = d.site_xmat[self.ins.mouth_site].reshape(3, 3)[:, 0]
        k = np.asarray(self.config.arm.stiffness)
        sides = sides or (("right",) if self.task == "cable_insertion" else SIDES)
        jp = np.zeros((3, m.nv))
        compliance = 0.0
        for side in sides:
            mujoco.mj_jacSite(m, d, jp, None, self.grasp_site[side])
            jac = jp[:, self.arm_dof[side]]
            compliance += float(a @ jac @ np.diag(1.0 / k) @ jac.T @ a)
        return 1.0 / compliance

    # ---------------------------------------------------- stages and phases

    def _held_roots(self) -> set[int]:
        return {self.graspables[k]["root"] for k in self.held.values() if k is not None}

    def _phase(self) -> int:
        d = self.data
        t = float(d.time)
        held_roots = self._held_roots()
        constrained = bool(
            self.ins is not None and self.engaged and not self.latched and held_roots
        )
        touching = [set(), set()]
        pressed = 0.0
        if d.ncon:
            geoms = d.contact.geom[: d.ncon]
            cat = self.geom_cat[geoms]
            roots = self.geom_root[geoms]
            force = np.zeros(6)
            for i, ((g1, g2), (c1, c2), (r1, r2)) in enumerate(zip(geoms, cat, roots, strict=True)):
                if c1 == 4 or c2 == 4:
                    pad, obj = (g1, r2) if c1 == 4 else (g2, r1)
                    touching[self.pad_side[pad]].add(int(obj))
                    continue
                if constrained:
                    continue
                # a held object pressed against the environment or against another object
                if (c1 == 2 and r1 in held_roots and (c2 == 1 or r2 != r1)) or (
                    c2 == 2 and r2 in held_roots and (c1 == 1 or r1 != r2)
                ):
                    mujoco.mj_contactForce(self.model, d, i, force)
                    pressed += abs(force[0])
        constrained = constrained or pressed > self.config.contact_force_threshold
        grasping = False
        for si, side in enumerate(SIDES):
            held = self.held[side]
            if held is not None and t - self._hold_since[side] < 0.25:
                grasping = True
            held_root = None if held is None else self.graspables[held]["root"]
            if self._applied_grip[si] > 0.5 and any(r != held_root for r in touching[si]):
                grasping = True
        return stages.phase_code(
            constrained=constrained,
            grasping=grasping,
            holding=bool(held_roots),
            recently_released=(not held_roots) and t - self._last_release < 1.0,
        )

    def package_bottom(self) -> float:
        """Lowest point (m) of the package's segment boxes."""
        d = self.data
        half = np.asarray(self.config.package.segment_half_size)
        zs = d.geom_xpos[self.pkg_geoms, 2]
        rz = np.abs(d.geom_xmat[self.pkg_geoms].reshape(-1, 3, 3)[:, 2, :]) @ half
        return float(np.min(zs - rz))

    def _update_stages(self) -> None:
        s = self.stages
        if self.ins is not None:
            s["alignment"] = s["alignment"] or self.engaged
            s["full_insertion"] = s["full_insertion"] or self.latched
            return
        held = bool(self._held_roots())
        pos = self.data.xpos[self.pkg_bodies].copy()
        prev = self._pkg_prev if self._pkg_prev is not None else pos
        vel = (pos - prev) * COMMAND_HZ
        self._pkg_prev = pos
        pk = self.config.package
        s["pickup"] = s["pickup"] or stages.lifted(self.package_bottom(), held, pk)
        if s["pickup"] and not s["placement"]:
            s["placement"] = stages.placed(
                pos,
                vel,
                held,
                mjcf.TRAY_POS[:2],
                mjcf.TRAY_INNER_HALF,
                mjcf.TRAY_WALL_HEIGHT,
                pk,
            )

    def _info(self, phase: int) -> dict:
        return {
            "stages": dict(self.stages),
            "phase": int(phase),
            "phase_name": PHASES[phase],
            "is_success": bool(self.stages[self.stage_names[-1]]),
            "time": float(self.data.time),
            "held": {
                s: (None if k is None else self.graspables[k]["name"]) for s, k in self.held.items()
            },
            "engaged": bool(self.engaged),
            "latched": bool(self.latched),
        }
