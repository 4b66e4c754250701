"""The supervision settings: one registry that data, trainer, report and CLI read.

A :class:`Setting` says which labels column supplies a policy's targets and
whether each target's loss is multiplied by its frame weight ``w_t`` (paper
eq. 7). The paper's four are registered here, in Table 1 order:

=========  ==================  ========  ==========================================
name       target column       weighted  targets
=========  ==================  ========  ==========================================
state      ``action.state``    no        future measured positions ``S_{t+d_j}``
command    ``action.command``  no        recorded commands ``U_t``
hybrid     ``action.hybrid``   no        command where ``score_t >= P60``, else state
csdw       ``action.command``  yes       commands, loss x ``w_t``
=========  ==================  ========  ==========================================

A fifth setting is one :func:`register_setting` call; every other part of the
pipeline (training set, trainer, report rows, CLI choices, config validation)
looks settings up here, so nothing else changes.
"""

from __future__ import annotations

from dataclasses import dataclass

from csdw_core.constants import ACTION_COMMAND, ACTION_HYBRID, ACTION_STATE, SETTINGS
from csdw_core.errors import ConfigError

LABEL_COLUMNS = (ACTION_COMMAND, ACTION_STATE, ACTION_HYBRID)
"""Target columns of ``labels.parquet`` a setting may read."""


@dataclass(frozen=True)
class Setting:
    """One supervision setting."""

    name: str
    """Short name (config values, run names, table rows)."""
    target: str
    """Labels column holding the per-frame targets (one of :data:`LABEL_COLUMNS`)."""
    weighted: bool
    """Multiply each target's loss by its frame weight ``w_t`` (eq. 7); needs weights.parquet."""
    title: str
    """Row label in reports (e.g. ``CSDW``)."""

    def __post_init__(self) -> None:
        if not self.name or not self.name.replace("_", "").isalnum():
            raise ValueError(f"setting name must be alphanumeric/underscore, got {self.name!r}")
        if self.target not in LABEL_COLUMNS:
            raise ValueError(f"setting target must be one of {LABEL_COLUMNS}, got {self.target!r}")


_REGISTRY: dict[str, Setting] = {}


def register_setting(setting: Setting, *, replace: bool = False) -> Setting:
    """Add ``setting`` to the registry (``replace`` to redefine an existing name)."""
    if setting.name in _REGISTRY and not replace and _REGISTRY[setting.name] != setting:
        raise ValueError(f"setting {setting.name!r} is already registered")
    _REGISTRY[setting.name] = setting
    return setting


def unregister_setting(name: str) -> None:
    """Remove a setting (tests); the paper's four cannot be removed."""
    if name in SETTINGS:
        raise ValueError(f"cannot unregister the paper's setting {name!r}")
    _REGISTRY.pop(name, None)


def get_setting(name: str, *, field: str = "setting") -> Setting:
    """The registered setting ``name``; ``ConfigError`` naming ``field`` otherwise."""
    try:
        return _REGISTRY[name]
    except KeyError:
        raise ConfigError(
            f"unknown setting {name!r}; choose from {list(_REGISTRY)}", field=field
        ) from None


def setting_names() -> tuple[str, ...]:
    """Every registered setting, the paper's four first (Table 1 order)."""
    return tuple(_REGISTRY)


for _s in (
    Setting("state", ACTION_STATE, weighted=False, title="State"),
    Setting("command", ACTION_COMMAND, weighted=False, title="Command"),
    Setting("hybrid", ACTION_HYBRID, weighted=False, title="Hybrid"),
    Setting("csdw", ACTION_COMMAND, weighted=True, title="CSDW"),
):
    register_setting(_s)
