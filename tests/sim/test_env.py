"""Env contract: check_env on every task, seeded resets, spaces, latency, time limit, plugin."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import csdw_core.sim
from csdw_core.constants import GYM_IDS, PHASES, TASK_STAGES, TASKS
from csdw_core.errors import ConfigError
from csdw_core.sim import CHANNELS, SimConfig, make_env


@pytest.mark.parametrize("task", TASKS)
def test_check_env_and_contract(task):
    env = gym.make(GYM_IDS[task]).unwrapped
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=3)
    assert obs["agent_pos"].shape == (14,) and obs["agent_pos"].dtype == np.float32
    assert obs["environment_state"].shape == env.observation_space["environment_state"].shape
    assert env.action_space.shape == (14,)
    assert set(info["stages"]) == set(TASK_STAGES[task]) and not any(info["stages"].values())
    assert PHASES[info["phase"]] == "free" and info["is_success"] is False
    # grippers open at home: the measured opening is the full opening (m), command 0
    assert obs["agent_pos"][6] == pytest.approx(env.config.gripper.max_opening, abs=2e-3)
    env.close()


def test_channel_order():
    assert CHANNELS[:7] == (
        "left_waist",
        "left_shoulder",
        "left_elbow",
        "left_forearm_roll",
        "left_wrist_angle",
        "left_wrist_rotate",
        "left_gripper",
    )
    assert CHANNELS[7] == "right_waist" and CHANNELS[13] == "right_gripper"


@pytest.mark.parametrize("task", TASKS)
def test_seeded_resets_are_reproducible(task):
    def rollout(seed):
        env = make_env(task)
        obs, _ = env.reset(seed=seed)
        rng = np.random.default_rng(0)
        traj = [obs["environment_state"]]
        for _ in range(10):
            a = env.home_action() + rng.normal(0, 0.05, 14) * (np.arange(14) % 7 != 6)
            obs, *_ = env.step(a)
            traj.append(obs["agent_pos"])
        env.close()
        return np.concatenate(traj)

    np.testing.assert_array_equal(rollout(5), rollout(5))
    assert not np.allclose(rollout(5)[:7], rollout(6)[:7])  # other seed, other object start


def test_unknown_task_and_bad_action():
    with pytest.raises(ConfigError) as info:
        make_env("peg_in_hole")
    assert info.value.field == "task"
    assert csdw_core.sim.resolve_task("CableInsertion-v0") == "cable_insertion"
    assert csdw_core.sim.resolve_task("csdw/PackageTransfer-v0") == "package_transfer"
    env = make_env("cable_insertion")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.full(14, np.nan))


def _waist_response(latency_ms: float) -> tuple[np.ndarray, np.ndarray]:
    env = make_env("package_transfer", SimConfig(latency_ms=latency_ms))
    env.record_samples = True
    env.reset(seed=0)
    a = env.home_action()
    a[0] += 0.3  # step the left waist command
    for _ in range(15):
        env.step(a)
    t = np.array([s[0] for s in env.state_samples])
    q = np.array([s[1][0] for s in env.state_samples])
    return t, q - env.home_q[0]


def test_command_latency_delays_the_response():
    t0, q0 = _waist_response(0.0)
    t1, q1 = _waist_response(100.0)
    moved0 = t0[np.argmax(np.abs(q0) > 1e-3)]
    moved1 = t1[np.argmax(np.abs(q1) > 1e-3)]
    assert moved0 < 0.04
    assert moved1 == pytest.approx(moved0 + 0.1, abs=0.015)
    # finite stiffness: the state approaches the command over several frames, not at once
    assert 0.05 < q0[np.searchsorted(t0, 0.05)] < 0.29
    assert q0[-1] == pytest.approx(0.3, abs=0.01)


def test_time_limit_truncates():
    limits = {t: 2.0 for t in TASKS}
    env = make_env("cable_insertion", SimConfig(time_limit_s=limits))
    env.reset(seed=0)
    for k in range(60):
        _, _, terminated, truncated, _ = env.step(env.home_action())
        assert not terminated
        assert truncated == (k == 59)


@pytest.mark.slow  # importing lerobot takes ~10 s
@pytest.mark.parametrize("task", TASKS)
def test_lerobot_factory_builds_the_env(task):
    from lerobot.envs.factory import make_env as lerobot_make_env
    from lerobot.envs.factory import make_env_config

    import csdw_core.sim.lerobot_env  # noqa: F401  (registers --env.type=csdw)

    name = GYM_IDS[task].split("/", 1)[1]
    cfg = make_env_config("csdw", task=name)
    assert (
        cfg.features["environment_state"].shape
        == make_env(task).observation_space["environment_state"].shape
    )
    envs = lerobot_make_env(cfg, n_envs=1)
    vec = envs["csdw"][0]
    obs, _ = vec.reset(seed=[0])
    assert obs["agent_pos"].shape == (1, 14)
    _, _, terminated, truncated, _ = vec.step(np.zeros((1, 14), dtype=np.float32))
    assert not terminated[0] and not truncated[0]
    vec.close()


def test_pixels_render_or_fail_clearly():
    env = make_env("cable_insertion", obs_type="pixels_agent_pos", image_size=(48, 64))
    try:
        obs, _ = env.reset(seed=0)
    except RuntimeError as exc:
        pytest.skip(f"no offscreen GL here: {exc}")
    img = obs["pixels"]["top"]
    assert img.shape == (48, 64, 3) and img.dtype == np.uint8 and img.std() > 1.0
    env.close()
