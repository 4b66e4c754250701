"""The shared env core of the benchmark: one Gymnasium class for every registered task.

The core owns the robot (``arena.xml``), impedance control, command latency,
grasp welds, stepping, rendering and the obs/info layout; it knows no task by
name. Everything task-specific (scene, objects, start poses, engagement
mechanics, stages, the task's part of the phase) is a
:class:`~csdw_core.sim.task_base.SimTask` from ``csdw_core/sim/tasks/<task>/``,
looked up in the registry (:mod:`csdw_core.sim.registry`).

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

Insertion (the insertion tasks): see :mod:`csdw_core.sim.tasks.insertion`
(carriage, detent actuator, stage definitions).

Version history: v0 (this version).
"""

from __future__ import annotations

import collections
import math
import os
from typing import ClassVar

import gymnasium as gym
import mujoco
import numpy as np

from csdw_core.constants import PHASES
from csdw_core.errors import ConfigError
from csdw_core.sim import scene
from csdw_core.sim.config import ARM_JOINTS, COMMAND_HZ, STATE_HZ, SimConfig
from csdw_core.sim.phase import phase_code
from csdw_core.sim.registry import TASK_TEXT, get_task, task_meta
from csdw_core.sim.scene import SIDES
from csdw_core.sim.task_base import SimTask

CHANNELS = tuple(f"{side}_{j}" for side in SIDES for j in (*ARM_JOINTS, "gripper"))
"""The 14 robot channels, in ``agent_pos`` / action order."""

__all__ = ["CHANNELS", "SIDES", "TASK_TEXT", "CsdwSimEnv", "rel_pose", "task_objects"]


def task_objects(task: str) -> tuple[str, ...]:
    """Bodies whose poses make up ``environment_state`` of ``task`` (7 numbers each)."""
    return get_task(task).task_cls.objects


def rel_pose(d: mujoco.MjData, b1: int, b2: int) -> tuple[np.ndarray, np.ndarray]:
    """Pose of body ``b2`` in the frame of body ``b1`` (position ``(3,)``, quaternion ``(4,)``)."""
    r1 = d.xmat[b1].reshape(3, 3)
    pos = r1.T @ (d.xpos[b2] - d.xpos[b1])
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, (r1.T @ d.xmat[b2].reshape(3, 3)).ravel())
    return pos, quat


def _quat_yaw(yaw: float) -> np.ndarray:
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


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

    The task's own state and probes (``engaged``, ``latched``, ``ins_cfg``,
    ``tip_in_mouth()``, ``depth()``, ``axial_stiffness()``,
    ``package_bottom()``, ...) are read through the env from its
    :class:`~csdw_core.sim.task_base.SimTask` (``env.sim_task``).

    Args:
        task: a registered short task name (``csdw_core.sim.registry.registered()``).
        config: a :class:`SimConfig` (or a dict of its fields); default config if None.
        obs_type: ``"state"`` or ``"pixels_agent_pos"`` (adds the top camera).
        render_mode: None or ``"rgb_array"``.
        terminate_on_success: end the episode at the final stage.
        image_size: ``(H, W)`` of rendered images.
    """

    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"], "render_fps": COMMAND_HZ}

    def __init__(
        self,
        task: str,
        config: SimConfig | dict | None = None,
        obs_type: str = "state",
        render_mode: str | None = None,
        terminate_on_success: bool = True,
        image_size: tuple[int, int] = (240, 320),
    ) -> None:
        meta = task_meta(task)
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
        self.sim_task: SimTask = get_task(task).make()
        self.stage_names = self.sim_task.stages
        self.model = scene.build_model(self.sim_task, self.config)
        self.data = mujoco.MjData(self.model)
        self._index()
        self.sim_task.bind(self)
        self._renderer = None
        self.record_samples = False
        self.state_samples: list[tuple[float, np.ndarray]] = []

        lo = np.zeros(14, dtype=np.float32)
        hi = np.ones(14, dtype=np.float32)
        for s in range(2):
            for j in range(6):
                lo[7 * s + j], hi[7 * s + j] = scene.JOINT_RANGES[j]
        self.action_space = gym.spaces.Box(lo, hi, dtype=np.float32)
        spaces = {
            "agent_pos": gym.spaces.Box(-np.inf, np.inf, (14,), dtype=np.float32),
            "environment_state": gym.spaces.Box(
                -np.inf, np.inf, (7 * len(self.sim_task.objects),), dtype=np.float32
            ),
        }
        if obs_type == "pixels_agent_pos":
            h, w = self.image_size
            spaces["pixels"] = gym.spaces.Dict(
                {"top": gym.spaces.Box(0, 255, (h, w, 3), dtype=np.uint8)}
            )
        self.observation_space = gym.spaces.Dict(spaces)
        self.time_limit = float(self.config.time_limit_s.get(task, meta.time_limit_s))

    def __getattr__(self, name: str):
        # the task's state and probes (engaged, ins_cfg, axial_stiffness(), ...); only
        # reached for names the env itself lacks
        if name.startswith("__") or "sim_task" not in self.__dict__:
            raise AttributeError(name)
        try:
            return getattr(self.__dict__["sim_task"], name)
        except AttributeError:
            raise AttributeError(
                f"{type(self).__name__} of {self.task} has no attribute {name!r}"
            ) from None

    # ------------------------------------------------------------------ indexing

    def model_id(self, kind: mujoco.mjtObj, name: str) -> int:
        """The id of the model element ``name`` of type ``kind`` (ConfigError if absent)."""
        i = mujoco.mj_name2id(self.model, kind, name)
        if i < 0:
            raise ConfigError(
                f"{kind.name.removeprefix('mjOBJ_').lower()} {name!r} is not in the model of "
                f"{self.task}",
                file=self.sim_task.scene_path,
                field=name,
            )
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
            jids = [self.model_id(J, f"{side}_{n}") for n in ARM_JOINTS]
            self.arm_qadr[side] = np.array([m.jnt_qposadr[j] for j in jids])
            self.arm_dof[side] = np.array([m.jnt_dofadr[j] for j in jids])
            fj = [self.model_id(J, f"{side}_finger_{k}") for k in "ab"]
            self.finger_qadr[side] = np.array([m.jnt_qposadr[j] for j in fj])
            self.finger_dof[side] = np.array([m.jnt_dofadr[j] for j in fj])
            self.hand_body[side] = self.model_id(B, f"{side}_hand")
            self.grasp_site[side] = self.model_id(S, f"{side}_grasp")
            act_arm.append([self.model_id(A, f"{side}_{n}") for n in ARM_JOINTS])
            act_finger.append([self.model_id(A, f"{side}_finger_{k}") for k in "ab"])
        self._act_arm = np.array(act_arm)  # (2, 6)
        self._act_finger = np.array(act_finger)  # (2, 2)
        self._n_robot_act = 16
        self.half_open = cfg.gripper.max_opening / 2
        self.obj_bodies = np.array([self.model_id(B, n) for n in self.sim_task.objects])
        self.graspables = []
        for name in self.sim_task.graspables:
            body = self.model_id(B, name)
            self.graspables.append(
                {
                    "name": name,
                    "body": body,
                    "root": int(m.body_rootid[body]),
                    "width": self.sim_task.grasp_width(name, cfg),
                    "site": {s: self.model_id(S, f"{name}_grasp_{s}") for s in SIDES},
                    "eq": {s: self.model_id(E, f"{s}_holds_{name}") for s in SIDES},
                }
            )
        # geom categories from their collision bits: 1 env, 2 object, 4 pad
        self.geom_cat = m.geom_contype.copy()
        self.geom_root = m.body_rootid[m.geom_bodyid].copy()
        self.pad_side = np.full(m.ngeom, -1)
        for si, side in enumerate(SIDES):
            for k in "ab":
                self.pad_side[self.model_id(mujoco.mjtObj.mjOBJ_GEOM, f"{side}_pad_{k}")] = si
        self.substeps = cfg.substeps
        self.sample_every = cfg.physics_hz // STATE_HZ
        self.latency_steps = round(cfg.latency_ms * cfg.physics_hz / 1000.0)
        self.home_q = np.array(scene.HOME_Q)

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
        self.sim_task.reset()
        mujoco.mj_forward(m, d)
        mujoco.mj_step(m, d, int(0.1 * cfg.physics_hz))  # settle objects on the table
        d.time = 0.0
        self._n = 0
        self._queue: collections.deque = collections.deque()
        self._applied_grip = np.zeros(2)
        self.held: dict[str, int | None] = {"left": None, "right": None}
        self._hold_since = {"left": -1.0, "right": -1.0}
        self._last_release = -10.0
        self.stages = dict.fromkeys(self.stage_names, False)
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
        self.sim_task.update_stages(self.stages)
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

    def place_free_body(self, name: str, x: float, y: float, z: float) -> None:
        """Put the free body ``name`` (its free joint has the same name) at a jittered start.

        Draws from ``np_random``: x offset, y offset, then yaw, each uniform within
        ``object_start_jitter`` / ``object_yaw_jitter_deg``; the task calls it
        from :meth:`SimTask.reset`, in a fixed order.
        """
        rng, cfg, d = self.np_random, self.config, self.data
        j = cfg.object_start_jitter
        yj = math.radians(cfg.object_yaw_jitter_deg)
        a = int(self.model.jnt_qposadr[self.model_id(mujoco.mjtObj.mjOBJ_JOINT, name)])
        d.qpos[a : a + 3] = (x + rng.uniform(-j, j), y + rng.uniform(-j, j), z)
        d.qpos[a + 3 : a + 7] = _quat_yaw(rng.uniform(-yj, yj))

    # --------------------------------------------------------- physics events

    def _on_sample(self) -> None:
        if self.record_samples:
            self.state_samples.append((self._n / self.config.physics_hz, self.agent_pos()))
        self._grasp_logic()
        self.sim_task.on_sample()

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
                    pos, quat = rel_pose(d, self.hand_body[side], obj["body"])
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

    # ---------------------------------------------------- stages and phases

    def held_roots(self) -> set[int]:
        """Root bodies of the objects the hands hold now."""
        return {self.graspables[k]["root"] for k in self.held.values() if k is not None}

    def _phase(self) -> int:
        d = self.data
        t = float(d.time)
        held_roots = self.held_roots()
        constrained = bool(self.sim_task.constrained() and held_roots)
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
        return phase_code(
            constrained=constrained,
            grasping=grasping,
            holding=bool(held_roots),
            recently_released=(not held_roots) and t - self._last_release < 1.0,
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
            "engaged": bool(self.sim_task.engaged),
            "latched": bool(self.sim_task.latched),
        }
