"""The interface between the shared env core and one task (after dm_control's Physics/Task split).

The core (:class:`csdw_core.sim.env.CsdwSimEnv`) owns the robot, impedance
control, latency, grasp welds, stepping, rendering and the obs/info layout; a
:class:`SimTask` owns what is particular to a task: its scene (``scene.xml``
plus :meth:`SimTask.configure_scene`), the objects of ``environment_state``,
the graspables, how an episode starts (:meth:`SimTask.reset`), what happens at
each 100 Hz state sample (:meth:`SimTask.on_sample`), its success stages
(:meth:`SimTask.update_stages`) and its input to the ground-truth phase
(:meth:`SimTask.constrained`). One instance per env holds the task's
per-episode state; :meth:`SimTask.bind` gives it the env once the model exists.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, ClassVar, Protocol

from csdw_core.sim_registry import TaskMeta

if TYPE_CHECKING:
    import mujoco
    import numpy as np

    from csdw_core.sim.config import SimConfig


class SimEnv(Protocol):
    """What the env core offers a task (:class:`csdw_core.sim.env.CsdwSimEnv` implements it)."""

    model: mujoco.MjModel
    data: mujoco.MjData
    config: SimConfig
    grasp_site: dict[str, int]
    """Grasp-site id of each hand."""
    arm_dof: dict[str, np.ndarray]
    """``(6,)`` dof addresses of each arm's joints."""

    def model_id(self, kind: mujoco.mjtObj, name: str) -> int:
        """The id of a named model element (ConfigError naming the scene if absent)."""
        ...

    def place_free_body(self, name: str, x: float, y: float, z: float) -> None:
        """Put a free body at a jittered start pose (draws from the env's ``np_random``)."""
        ...

    def held_roots(self) -> set[int]:
        """Root bodies of the objects the hands hold now."""
        ...


class SimTask:
    """One task of the benchmark. Subclass it as ``Task`` in ``tasks/<name>/task.py``.

    Class attributes to set:
        objects: bodies whose poses make up ``environment_state`` (7 numbers each).
        grasp_widths: graspable bodies and their width across the fingers (m), in the
            order their hand welds are made; override :meth:`grasp_width` for widths
            that come from the config.

    Args:
        meta: the task's metadata (``task.toml``).
    """

    objects: ClassVar[tuple[str, ...]] = ()
    grasp_widths: ClassVar[dict[str, float | None]] = {}

    engaged: bool = False
    """An engagement (insertion) holds the manipulated part; reported in ``info``."""
    latched: bool = False
    """The engaged part latched; reported in ``info``."""

    def __init__(self, meta: TaskMeta) -> None:
        self.meta = meta
        self.env: SimEnv | None = None

    @property
    def name(self) -> str:
        """The short task name."""
        return self.meta.name

    @property
    def stages(self) -> tuple[str, ...]:
        """The success stages, in order (the last is success)."""
        return self.meta.stages

    @property
    def scene_path(self) -> Path:
        """The task's MJCF (``scene.xml`` in its folder)."""
        return self.meta.folder / "scene.xml"

    @property
    def graspables(self) -> tuple[str, ...]:
        """Names of the graspable bodies."""
        return tuple(self.grasp_widths)

    def grasp_width(self, name: str, cfg: SimConfig) -> float:
        """Width (m) of graspable ``name`` across the fingers under ``cfg``."""
        width = self.grasp_widths[name]
        if width is None:
            raise NotImplementedError(f"{type(self).__name__} must give the width of {name}")
        return width

    # ----------------------------------------------------------------- hooks

    def configure_scene(self, spec: mujoco.MjSpec, cfg: SimConfig) -> None:
        """Apply the config's knobs to the task's part of the loaded scene (default: none)."""

    def bind(self, env: SimEnv) -> None:
        """Look up the task's model ids once ``env.model`` exists."""
        self.env = env

    def reset(self) -> None:
        """Start an episode: restore the task's model state and place its objects.

        Called after the robot is at home and before the objects settle; draw
        object poses with ``self.env.place_free_body`` (the env's ``np_random``).
        """

    def on_sample(self) -> None:
        """At each 100 Hz state sample, after the core's grasp logic (default: nothing)."""

    def constrained(self) -> bool:
        """Whether the task's mechanism constrains a held object now (phase input).

        The core adds held objects pressed against the environment; a task with
        an engagement (insertion) reports it here. Default: False.
        """
        return False

    def update_stages(self, stages: dict[str, bool]) -> None:
        """Update ``stages`` (reached so far) at the end of a command period."""
        raise NotImplementedError
