"""Sim tasks as units: the registry, a toy task from a folder, per-task determinism and spec."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from mcap.reader import make_reader

import csdw_core.sim as sim
from csdw_core.constants import GYM_IDS, TASK_STAGES, TASKS
from csdw_core.errors import ConfigError
from csdw_core.io.configs import load_model
from csdw_core.sim import recorder, scene
from csdw_core.sim.config import SimConfig
from csdw_core.sim.registry import get_task, registered, unregister_task
from csdw_core.sim.teleop import run_demo

TOY = Path(__file__).parent / "toy_tasks" / "toy_lift"


@pytest.fixture
def toy(tmp_path):
    """The toy task copied into a fresh folder and registered; unregistered afterwards."""
    folder = tmp_path / "toy_lift"
    shutil.copytree(TOY, folder)
    entry = sim.register_task_folder(folder)
    yield entry
    unregister_task("toy_lift")


def test_constants_come_from_the_registry_without_mujoco():
    code = (
        "import sys, csdw_core.constants as c;"
        "heavy = sorted({m.split('.')[0] for m in sys.modules} & {'mujoco', 'gymnasium', 'numpy'});"
        "print(heavy, c.TASKS, sorted(c.GYM_IDS.values()))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout
    assert out.startswith("[] ")
    assert TASKS == ("cable_insertion", "connector_mating", "package_transfer")
    assert GYM_IDS == {
        "cable_insertion": "csdw/CableInsertion-v0",
        "connector_mating": "csdw/ConnectorMating-v0",
        "package_transfer": "csdw/PackageTransfer-v0",
    }
    assert TASK_STAGES["connector_mating"] == ("alignment", "full_insertion")
    assert TASK_STAGES["package_transfer"] == ("pickup", "placement")
    assert registered()[: len(TASKS)] == TASKS


def test_toy_task_from_a_folder_passes_check_env(toy):
    assert "toy_lift" in registered() and sim.resolve_task("ToyLift-v0") == "toy_lift"
    assert "gym_csdw/ToyLift-v0" in gym.registry
    env = gym.make("csdw/ToyLift-v0").unwrapped
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=0)
    assert obs["environment_state"].shape == (7,)  # one object: the cube
    assert set(info["stages"]) == {"grasped", "lifted"} and info["engaged"] is False
    assert env.time_limit == 8.0  # its task.toml default: the config has no entry for it
    for _ in range(5):
        obs, *_ = env.step(env.home_action())
        assert env.observation_space.contains(obs)
    env.close()
    # the config knob its configure_scene applies reaches the model
    slippery = sim.make_env("toy_lift", SimConfig(object_friction=0.4))
    gid = slippery.model_id(mujoco.mjtObj.mjOBJ_GEOM, "cube")
    assert slippery.model.geom_friction[gid, 0] == pytest.approx(0.4)


def test_toy_task_demo_records_an_mcap(toy, tmp_path):
    demo = run_demo("toy_lift", 0)
    assert demo.success and demo.stage_frames["grasped"] < demo.stage_frames["lifted"]
    path = recorder.write_mcap(demo, tmp_path / "toy.mcap")
    with open(path, "rb") as f:
        meta = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
    assert meta["episode"]["task"] == "toy_lift"
    assert meta["episode"]["task_text"] == toy.meta.text


def test_registry_rejects_bad_folders(tmp_path, toy):
    bad = tmp_path / "bad_meta"
    shutil.copytree(TOY, bad)
    (bad / "task.toml").write_text('gym_id = "csdw/BadMeta-v0"\ntext = "x"\ntime_limit_s = 5\n')
    with pytest.raises(ConfigError) as info:
        sim.register_task_folder(bad)
    assert info.value.file == str(bad / "task.toml") and "stages" in str(info.value)

    taken = tmp_path / "other_lift"
    shutil.copytree(TOY, taken)  # same gym id as the registered toy
    with pytest.raises(ConfigError) as info:
        sim.register_task_folder(taken)
    assert info.value.field == "gym_id"

    no_class = tmp_path / "no_class"
    shutil.copytree(TOY, no_class)
    (no_class / "task.toml").write_text(
        (TOY / "task.toml").read_text().replace("ToyLift", "NoClass")
    )
    (no_class / "task.py").write_text("X = 1\n")
    with pytest.raises(ConfigError, match="class Task"):
        sim.register_task_folder(no_class)
    assert "no_class" not in registered()  # a failed registration leaves nothing behind

    with pytest.raises(ConfigError) as info:
        load_model(SimConfig, None, time_limit_s=dict.fromkeys((*TASKS, "no_such_task"), 5.0))
    assert info.value.field == "time_limit_s"
    # a registered run-time task may have a time limit in the config
    assert SimConfig(time_limit_s=dict.fromkeys((*TASKS, "toy_lift"), 5.0)).time_limit_s


def _rollout(task: str, seed: int, steps: int = 12) -> list[np.ndarray]:
    env = sim.make_env(task)
    obs, info = env.reset(seed=seed)
    env.action_space.seed(seed)
    out = [obs["agent_pos"], obs["environment_state"]]
    infos = [info]
    for _ in range(steps):
        a = env.home_action() + 0.05 * (env.action_space.sample() - 0.5)
        obs, reward, terminated, truncated, info = env.step(a)
        assert env.observation_space.contains(obs)
        assert isinstance(reward, float) and not terminated and not truncated
        out += [obs["agent_pos"], obs["environment_state"]]
        infos.append(info)
    env.close()
    return out, infos


@pytest.mark.parametrize("task", registered())
def test_every_registered_task_is_deterministic_and_conforms(task):
    meta = get_task(task).meta
    a, info_a = _rollout(task, 7)
    b, info_b = _rollout(task, 7)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert info_a == info_b
    # the registered gym ids build this task's env, with the task's stages and objects
    for gym_id in (meta.gym_id, meta.lerobot_id):
        env = gym.make(gym_id).unwrapped
        assert env.task == task and env.stage_names == meta.stages
        n_obj = len(get_task(task).task_cls.objects)
        assert env.observation_space["environment_state"].shape == (7 * n_obj,)
        env.close()
    assert set(info_a[-1]["stages"]) == set(meta.stages)
    assert sim.TASK_TEXT[task] == meta.text


def _mjb(model: mujoco.MjModel) -> bytes:
    buf = np.zeros(mujoco.mj_sizeModel(model), dtype=np.uint8)
    mujoco.mj_saveModel(model, None, buf)
    return buf.tobytes()


def test_scene_knobs_are_applied_to_the_loaded_mjcf():
    """Config knobs reach the compiled model (known answers from the scene's geometry)."""
    cfg = SimConfig(
        physics_hz=900,
        gripper={"max_opening": 0.08},
        cable={"clearance": 0.005, "detent_depth": 0.01, "seat_travel": 0.008},
        package={"segment_half_size": (0.03, 0.02, 0.012)},
        arm={"gravity_compensation": False},
    )
    cable = scene.build_model(get_task("cable_insertion").make(), cfg)

    def geom(m, name):
        return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)

    assert cable.opt.timestep == pytest.approx(1 / 900, rel=1e-8)
    # socket side wall: hole half (plug 0.012 + clearance 0.005) plus the wall's half (0.008)
    assert cable.geom_pos[geom(cable, "socket_l"), 1] == pytest.approx(0.025)
    slide = mujoco.mj_name2id(cable, mujoco.mjtObj.mjOBJ_JOINT, "socket_slide")
    assert tuple(cable.jnt_range[slide]) == pytest.approx((-0.01, 0.018))
    finger = mujoco.mj_name2id(cable, mujoco.mjtObj.mjOBJ_JOINT, "left_finger_a")
    assert cable.jnt_range[finger, 1] == pytest.approx(0.04)
    assert not cable.body_gravcomp.any()
    pkg = scene.build_model(get_task("package_transfer").make(), cfg)
    np.testing.assert_allclose(pkg.geom_size[geom(pkg, "pkg_1")], (0.03, 0.02, 0.012))
    body = mujoco.mj_name2id(pkg, mujoco.mjtObj.mjOBJ_BODY, "pkg_1")
    assert pkg.body_pos[body, 0] == pytest.approx(2 * 0.03 + 0.004)
    # the same config compiles to the same model; the default one differs from it
    assert _mjb(cable) == _mjb(scene.build_model(get_task("cable_insertion").make(), cfg))
    default = scene.build_model(get_task("cable_insertion").make(), SimConfig())
    assert _mjb(cable) != _mjb(default)
    assert default.body_gravcomp.any()


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (("box", "nope"), None),  # invalid MJCF: MuJoCo's parser rejects it
        (('name="cube_grasp_left"', 'name="cube_grip_left"'), "cube_grasp_left"),  # lost site
    ],
)
def test_broken_scene_names_the_file(tmp_path, edit, field):
    folder = tmp_path / "toy_lift"
    shutil.copytree(TOY, folder)
    scene_xml = folder / "scene.xml"
    scene_xml.write_text(scene_xml.read_text().replace(*edit))
    sim.register_task_folder(folder)
    try:
        with pytest.raises(ConfigError) as info:
            sim.make_env("toy_lift")
        assert info.value.file == str(scene_xml) and info.value.field == field
    finally:
        unregister_task("toy_lift")
