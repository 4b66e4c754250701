"""The scripted teleoperator: closed-loop, human-like demonstrations of each task.

Like a person watching the robot, the operator plans each motion from the
*measured* scene (object poses, the object's pose in the hand, the socket's
mouth) and drives the *commanded* configuration: end-effector targets move
along minimum-jerk segments with randomised via-points, speed and pauses, plus
low-passed hand tremor; damped-least-squares inverse kinematics (``mj_jacSite``)
runs on the commanded joints, not the measured ones. Grasps are sometimes
abandoned and redone. During insertion the operator servoes the plug tip onto
the socket axis from what it sees, then commands the plug a distance ``c``
beyond the seat and holds that command until the latch engages (pushing
further if it does not), then relaxes the command back to the measured pose
and lets go.

Each task's script (the order of skills: grasp, hand over, insert, place) is
``script.py`` in its folder (``csdw_core/sim/tasks/<task>/``); the skills they
compose are the :class:`Operator`'s methods here.

Public API: :func:`run_demo` ``(task, seed, config=None) -> Demo``.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Generator
from dataclasses import dataclass, field

import mujoco
import numpy as np

from csdw_core.sim import scene
from csdw_core.sim.config import COMMAND_HZ, SimConfig
from csdw_core.sim.env import SIDES, CsdwSimEnv
from csdw_core.sim.registry import SCRIPTS

Script = Generator[None, None, None]
DT = 1.0 / COMMAND_HZ


@dataclass
class Demo:
    """One demonstration, frame-aligned at 30 Hz (frame ``t`` at ``t / 30`` s).

    Attributes:
        task: short task name.
        seed: the env seed (object start poses) and operator seed.
        commands: ``(T, 14)`` operator commands ``u_t`` issued at frame ``t``.
        states: ``(T, 14)`` measured joint positions ``s_t`` at frame ``t`` (before ``u_t``).
        env_state: ``(T, D_e)`` object poses at frame ``t``.
        phases: ``(T,)`` ground-truth phase codes at frame ``t``.
        stages: ``(T, S)`` stage flags reached by frame ``t`` (``stage_names`` order).
        stage_names: the task's stages.
        state_times: ``(N,)`` times (s) of the 100 Hz state samples.
        state_samples: ``(N, 14)`` measured joint positions at ``state_times``.
        success: the operator reached the final stage.
        images: ``(T, H, W, 3)`` uint8 top-camera frames, or None.
    """

    task: str
    seed: int
    commands: np.ndarray
    states: np.ndarray
    env_state: np.ndarray
    phases: np.ndarray
    stages: np.ndarray
    stage_names: tuple[str, ...]
    state_times: np.ndarray
    state_samples: np.ndarray
    success: bool
    images: np.ndarray | None = None
    stage_frames: dict[str, int | None] = field(default_factory=dict)

    @property
    def num_frames(self) -> int:
        return int(self.commands.shape[0])

    @property
    def times(self) -> np.ndarray:
        """``(T,)`` frame times (s)."""
        return np.arange(self.num_frames) / COMMAND_HZ


def min_jerk(s: float) -> float:
    """Minimum-jerk profile ``10 s^3 - 15 s^4 + 6 s^5`` on ``s`` in [0, 1]."""
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10 - 15 * s + 6 * s * s)


def _rotvec(r: np.ndarray) -> np.ndarray:
    """Axis-angle vector of a rotation matrix ``(3, 3)``."""
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(r).ravel())
    v = np.zeros(3)
    mujoco.mju_quat2Vel(v, q, 1.0)
    return v


def _axis_rotation(rv: np.ndarray) -> np.ndarray:
    """Rotation matrix of an axis-angle vector."""
    angle = float(np.linalg.norm(rv))
    if angle < 1e-12:
        return np.eye(3)
    q = np.zeros(4)
    mujoco.mju_axisAngle2Quat(q, rv / angle, angle)
    r = np.zeros(9)
    mujoco.mju_quat2Mat(r, q)
    return r.reshape(3, 3)


def _slerp(r0: np.ndarray, r1: np.ndarray, s: float) -> np.ndarray:
    return _axis_rotation(_rotvec(r1 @ r0.T) * s) @ r0


def align(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit vector ``a`` onto unit vector ``b``."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    axis = np.cross(a, b)
    s = np.linalg.norm(axis)
    if s < 1e-9:
        return np.eye(3)
    return _axis_rotation(axis / s * math.atan2(s, float(a @ b)))


class Operator:
    """Commanded configuration, IK and the motion primitives of the scripts.

    Args:
        env: the env being teleoperated (read for what the operator sees).
        rng: the operator's random generator.
    """

    def __init__(self, env: CsdwSimEnv, rng: np.random.Generator) -> None:
        self.env = env
        self.m = env.model
        self.cfg = env.config.operator
        self.kin = mujoco.MjData(self.m)
        self.rng = rng
        self.q = {s: env.home_q.copy() for s in SIDES}
        self.grip = dict.fromkeys(SIDES, 0.0)
        self.speed = float(rng.uniform(*self.cfg.speed))
        self.lo = np.array([r[0] for r in scene.JOINT_RANGES])
        self.hi = np.array([r[1] for r in scene.JOINT_RANGES])
        self.target = {s: self.fk(s, self.q[s]) for s in SIDES}
        self.tremor = {s: np.zeros(3) for s in SIDES}
        self._jp = np.zeros((3, self.m.nv))
        self._jr = np.zeros((3, self.m.nv))

    # ------------------------------------------------------------ kinematics

    def fk(self, side: str, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Grasp-site pose ``(p (3,), R (3, 3))`` of the commanded configuration ``q``."""
        self.kin.qpos[self.env.arm_qadr[side]] = q
        mujoco.mj_kinematics(self.m, self.kin)
        site = self.env.grasp_site[side]
        return self.kin.site_xpos[site].copy(), self.kin.site_xmat[site].reshape(3, 3).copy()

    def ik(self, side: str, p_goal: np.ndarray, r_goal: np.ndarray, iters: int = 4) -> None:
        """Damped least squares on the commanded joints toward the goal pose."""
        env, kin, m = self.env, self.kin, self.m
        q = self.q[side].copy()
        site = env.grasp_site[side]
        dofs = env.arm_dof[side]
        w_rot = 0.3
        for _ in range(iters):
            kin.qpos[env.arm_qadr[side]] = q
            mujoco.mj_kinematics(m, kin)
            mujoco.mj_comPos(m, kin)
            ep = p_goal - kin.site_xpos[site]
            er = _rotvec(r_goal @ kin.site_xmat[site].reshape(3, 3).T)
            if np.linalg.norm(ep) < 2e-5 and np.linalg.norm(er) < 2e-4:
                break
            mujoco.mj_jacSite(m, kin, self._jp, self._jr, site)
            jac = np.vstack([self._jp[:, dofs], w_rot * self._jr[:, dofs]])
            e = np.concatenate([ep, w_rot * er])
            dq = jac.T @ np.linalg.solve(jac @ jac.T + 1e-4 * np.eye(6), e)
            n = np.linalg.norm(dq)
            if n > 0.25:
                dq *= 0.25 / n
            q = np.clip(q + dq, self.lo, self.hi)
        self.q[side] = q

    def action(self) -> np.ndarray:
        """The ``(14,)`` command of this step: IK of the (tremor-perturbed) targets."""
        a = np.zeros(14)
        sigma = self.cfg.tremor_std
        for s, side in enumerate(SIDES):
            self.tremor[side] = 0.8 * self.tremor[side] + 0.6 * sigma * self.rng.standard_normal(3)
            p, r = self.target[side]
            self.ik(side, p + self.tremor[side], r)
            a[7 * s : 7 * s + 6] = self.q[side]
            a[7 * s + 6] = self.grip[side]
        return a

    # ------------------------------------------------------- what it sees

    def site_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        d = self.env.data
        i = mujoco.mj_name2id(self.m, mujoco.mjtObj.mjOBJ_SITE, name)
        return d.site_xpos[i].copy(), d.site_xmat[i].reshape(3, 3).copy()

    def body_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        d = self.env.data
        i = mujoco.mj_name2id(self.m, mujoco.mjtObj.mjOBJ_BODY, name)
        return d.xpos[i].copy(), d.xmat[i].reshape(3, 3).copy()

    def hand_pose(self, side: str) -> tuple[np.ndarray, np.ndarray]:
        """Measured grasp-site pose of a hand."""
        d, site = self.env.data, self.env.grasp_site[side]
        return d.site_xpos[site].copy(), d.site_xmat[site].reshape(3, 3).copy()

    def in_hand(self, side: str, body: str) -> tuple[np.ndarray, np.ndarray]:
        """Measured pose of ``body`` in the hand's grasp-site frame."""
        ph, rh = self.hand_pose(side)
        pb, rb = self.body_pose(body)
        return rh.T @ (pb - ph), rh.T @ rb

    @staticmethod
    def hand_for(obj_goal: tuple, rel: tuple) -> tuple[np.ndarray, np.ndarray]:
        """Hand pose that puts a held body at ``obj_goal`` given its pose ``rel`` in the hand."""
        pg, rg = obj_goal
        pr, rr = rel
        rh = rg @ rr.T
        return pg - rh @ pr, rh

    def top_down(self, side: str, axis: np.ndarray) -> np.ndarray:
        """Hand orientation pointing down with the fingers closing across ``axis`` (horizontal)."""
        ah = np.array([axis[0], axis[1], 0.0])
        ah /= np.linalg.norm(ah)
        close = np.cross([0.0, 0.0, 1.0], ah)
        natural = np.array([0.0, 1.0, 0.0]) if side == "left" else np.array([0.0, -1.0, 0.0])
        if close @ natural < 0:
            close = -close
        x = np.array([0.0, 0.0, -1.0])
        return np.column_stack([x, close, np.cross(x, close)])

    # ----------------------------------------------------------- primitives

    def hold(self, seconds: float) -> Script:
        for _ in range(max(1, round(seconds * COMMAND_HZ))):
            yield

    def hesitate(self) -> Script:
        if self.rng.random() < self.cfg.hesitation_prob:
            yield from self.hold(self.rng.uniform(*self.cfg.hesitation_s))

    def move(
        self,
        goals: dict[str, tuple[np.ndarray, np.ndarray]],
        speed: float | None = None,
        min_s: float = 0.4,
        via: dict[str, np.ndarray] | None = None,
        hesitate: bool = True,
    ) -> Script:
        """Minimum-jerk segments of the commanded targets to ``goals`` (optionally through ``via``)."""
        if hesitate:
            yield from self.hesitate()
        v = speed or self.speed
        starts = {s: self.target[s] for s in goals}
        legs = {}
        dur = min_s
        for s, (pg, rg) in goals.items():
            p0, r0 = starts[s]
            pts = [p0, *([via[s]] if via and s in via else []), pg]
            length = sum(np.linalg.norm(b - a) for a, b in itertools.pairwise(pts))
            ang = np.linalg.norm(_rotvec(rg @ r0.T))
            dur = max(dur, 1.875 * length / v, ang / 1.2)
            legs[s] = (pts, r0, rg)
        n = max(1, math.ceil(dur * COMMAND_HZ))
        for k in range(1, n + 1):
            sk = min_jerk(k / n)
            for s, (pts, r0, rg) in legs.items():
                self.target[s] = (_along(pts, sk), _slerp(r0, rg, sk))
            yield

    def gripper(self, side: str, value: float, seconds: float = 0.3) -> Script:
        g0 = self.grip[side]
        n = max(1, round(seconds * COMMAND_HZ))
        for k in range(1, n + 1):
            self.grip[side] = g0 + (value - g0) * k / n
            yield

    def wait(
        self, cond: Callable[[], bool], timeout: float | None = None
    ) -> Generator[None, None, bool]:
        n = int((timeout or self.cfg.segment_timeout_s) * COMMAND_HZ)
        for _ in range(n):
            if cond():
                return True
            yield
        return bool(cond())

    def jitter(self, scale: float = 1.0) -> np.ndarray:
        return self.rng.uniform(-1, 1, 3) * self.cfg.waypoint_jitter * scale

    # --------------------------------------------------------------- skills

    def grasp(self, side: str, obj: str, h_pre: float | None = None) -> Generator[None, None, bool]:
        """Approach from above, close on ``obj`` and wait until it is held (re-grasp sometimes)."""
        env = self.env
        k = next(i for i, g in enumerate(env.graspables) if g["name"] == obj)
        regrasp = self.rng.random() < self.cfg.regrasp_prob
        for attempt in range(4):
            p, _ = self.site_pose(f"{obj}_grasp_{side}")
            _, rb = self.body_pose(obj)
            r = self.top_down(side, rb[:, 0])
            pre = p + np.array([0.0, 0.0, h_pre or self.rng.uniform(0.05, 0.09)])
            yield from self.move({side: (pre, r)})
            p, _ = self.site_pose(f"{obj}_grasp_{side}")
            yield from self.move(
                {side: (p + self.jitter(0.05) * [1, 1, 0], r)}, speed=0.6 * self.speed
            )
            yield from self.gripper(side, 1.0, self.rng.uniform(0.25, 0.45))
            ok = yield from self.wait(lambda: env.held[side] == k, timeout=1.5)
            if ok and regrasp and attempt == 0:
                yield from self.hold(self.rng.uniform(0.1, 0.3))
                ok = False  # not happy with this grasp: let go and redo it
            if ok:
                yield from self.hold(self.rng.uniform(0.1, 0.3))
                return True
            yield from self.gripper(side, 0.0, 0.3)
            yield from self.wait(lambda: env.held[side] != k, timeout=1.0)
            p_now = self.target[side][0]
            yield from self.move(
                {side: (p_now + np.array([0, 0, 0.03]), self.target[side][1])}, min_s=0.3
            )
        return False

    def release(self, side: str, retreat: np.ndarray | None = None) -> Generator[None, None, bool]:
        env = self.env
        yield from self.gripper(side, 0.0, self.rng.uniform(0.25, 0.4))
        ok = yield from self.wait(lambda: env.held[side] is None, timeout=1.5)
        p, r = self.target[side]
        up = p + (retreat if retreat is not None else np.array([0.0, 0.0, 0.07]))
        yield from self.move({side: (up, r)}, min_s=0.4, hesitate=False)
        return ok

    def handover(
        self, obj: str, giver: str, taker: str, obj_goal_r: np.ndarray
    ) -> Generator[None, None, bool]:
        """Bring ``obj`` (held by ``giver``) to the handover pose; ``taker`` grasps it; giver lets go."""
        rel = self.in_hand(giver, obj)
        center = np.array([-0.02, -0.02, 0.2]) + self.jitter()
        p_obj_goal = center
        goal = self.hand_for((p_obj_goal, obj_goal_r), rel)
        via = {giver: (self.target[giver][0] + goal[0]) / 2 + [0, 0, 0.06] + self.jitter()}
        yield from self.move({giver: goal}, via=via)
        yield from self.hold(self.rng.uniform(0.1, 0.4))
        ok = yield from self.grasp(taker, obj, h_pre=self.rng.uniform(0.04, 0.06))
        if not ok:
            return False
        back = np.array([-0.06 if giver == "left" else 0.06, 0.0, 0.06])
        ok = yield from self.release(giver, retreat=back)
        return ok

    def insert(
        self, side: str, plug: str, tip_site: str, tip_axis: np.ndarray, mouth: str
    ) -> Generator[None, None, bool]:
        """Align the held plug with the socket, engage, push past the seat until latched."""
        env, c = self.env, self.env.ins_cfg
        rel = self.in_hand(side, plug)  # pose of the plug body in the hand (what the operator sees)
        pb, rb = self.body_pose(plug)
        p_tip_local = rb.T @ (self.site_pose(tip_site)[0] - pb)

        def plug_goal(depth: float) -> tuple[np.ndarray, np.ndarray]:
            pm, rm = self.site_pose(mouth)
            _, rb = self.body_pose(plug)
            r_goal = align(rb @ tip_axis, rm[:, 0]) @ rb
            p_goal = pm + rm[:, 0] * depth - r_goal @ p_tip_local
            return p_goal, r_goal

        def hand_goal(depth: float, corr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            p, r = self.hand_for(plug_goal(depth), rel)
            return p + corr, r

        corr = np.zeros(3)
        pre_depth = -self.rng.uniform(0.025, 0.045)
        via = {side: hand_goal(pre_depth, corr)[0] + self.jitter() + [0, 0, 0.04]}
        yield from self.move({side: hand_goal(pre_depth, corr)}, via=via)
        gain = self.cfg.servo_gain

        def servo(depth: float) -> None:
            nonlocal corr
            tip, _ = env.tip_in_mouth()
            _, rm = self.site_pose(mouth)
            err_local = np.array([depth - tip[0], -tip[1], -tip[2]]) * [0.0, 1.0, 1.0]
            corr = np.clip(corr + gain * (rm @ err_local), -0.02, 0.02)
            self.target[side] = hand_goal(depth, corr)

        for _attempt in range(3):
            for _ in range(int(self.rng.uniform(0.3, 0.6) * COMMAND_HZ)):
                servo(pre_depth)
                yield
            n = int(self.rng.uniform(0.8, 1.3) * COMMAND_HZ)
            goal_depth = 0.004
            for k in range(1, n + 1):
                servo(pre_depth + (goal_depth - pre_depth) * min_jerk(k / n))
                yield
                if env.engaged:
                    break
            for _ in range(int(1.0 * COMMAND_HZ)):
                if env.engaged:
                    break
                servo(goal_depth)
                yield
            if env.engaged:
                break
            pre_depth = -0.03
            yield from self.move({side: hand_goal(pre_depth, corr)}, min_s=0.5)
        if not env.engaged:
            return False
        yield from self.hesitate()
        # push: command the plug a distance c beyond the seat and hold it there until it latches
        overshoot = float(self.rng.uniform(*c.overshoot))
        start = self.target[side]
        for _attempt in range(4):
            goal = hand_goal(c.seat_depth + overshoot, corr)
            n = int(self.rng.uniform(0.8, 1.3) * COMMAND_HZ)
            p0 = self.target[side][0]
            for k in range(1, n + 1):
                sk = min_jerk(k / n)
                self.target[side] = (p0 + (goal[0] - p0) * sk, _slerp(start[1], goal[1], sk))
                yield
                if env.latched:
                    break
            ok = yield from self.wait(lambda: env.latched, timeout=self.rng.uniform(0.8, 1.5))
            if ok:
                break
            overshoot += c.overshoot_step
        if not env.latched:
            return False
        yield from self.hold(self.rng.uniform(0.1, 0.4))
        # relax: bring the command back to where the plug is (seated)
        p_meas, _ = self.hand_pose(side)
        yield from self.move({side: (p_meas, self.target[side][1])}, min_s=0.4, hesitate=False)
        return True


def _along(pts: list[np.ndarray], s: float) -> np.ndarray:
    """Point at arc-length fraction ``s`` of a polyline."""
    if len(pts) == 2:
        return pts[0] + (pts[1] - pts[0]) * s
    lens = np.array([np.linalg.norm(b - a) for a, b in itertools.pairwise(pts)])
    total = lens.sum()
    if total <= 0:
        return pts[-1].copy()
    d = s * total
    for a, b, ln in zip(pts[:-1], pts[1:], lens, strict=True):
        if d <= ln or ln == lens[-1]:
            return a + (b - a) * (d / ln if ln > 0 else 1.0)
        d -= ln
    return pts[-1].copy()


def run_demo(
    task: str,
    seed: int,
    config: SimConfig | None = None,
    *,
    pixels: bool = False,
    image_size: tuple[int, int] = (240, 320),
) -> Demo:
    """Record one demonstration of ``task`` by the scripted operator.

    The env is reset with ``seed`` (object start poses); the operator draws its
    own variability from a generator seeded with ``(seed, 1)``. The episode
    runs until the script ends (plus ``config.demo_tail_s``) or the time limit.
    """
    from csdw_core.sim import make_env, resolve_task

    task = resolve_task(task)
    env = make_env(
        task,
        config,
        terminate_on_success=False,
        obs_type="pixels_agent_pos" if pixels else "state",
        image_size=image_size,
    )
    env.record_samples = True
    try:
        obs, info = env.reset(seed=seed)
        op = Operator(env, np.random.default_rng([seed, 1]))
        script = SCRIPTS[task](op)
        cmds, states, envs, phases, stg, imgs = [], [], [], [], [], []
        stage_frames: dict[str, int | None] = dict.fromkeys(env.stage_names, None)
        tail = -1
        t = 0
        while True:
            if tail < 0:
                try:
                    next(script)
                except StopIteration:
                    tail = round(env.config.demo_tail_s * COMMAND_HZ)
            elif tail == 0:
                break
            else:
                tail -= 1
            a = op.action()
            cmds.append(a)
            states.append(obs["agent_pos"].astype(np.float64))
            envs.append(obs["environment_state"].astype(np.float64))
            phases.append(info["phase"])
            stg.append([info["stages"][s] for s in env.stage_names])
            for s in env.stage_names:
                if info["stages"][s] and stage_frames[s] is None:
                    stage_frames[s] = t
            if pixels:
                imgs.append(obs["pixels"]["top"])
            obs, _, _, truncated, info = env.step(a)
            t += 1
            if truncated:
                break
        samples = env.state_samples
        return Demo(
            task=task,
            seed=int(seed),
            commands=np.asarray(cmds),
            states=np.asarray(states),
            env_state=np.asarray(envs),
            phases=np.asarray(phases, dtype=np.int64),
            stages=np.asarray(stg, dtype=bool),
            stage_names=tuple(env.stage_names),
            state_times=np.array([s[0] for s in samples]),
            state_samples=np.array([s[1] for s in samples]),
            success=bool(info["stages"][env.stage_names[-1]]),
            images=np.asarray(imgs) if pixels else None,
            stage_frames=stage_frames,
        )
    finally:
        env.close()
