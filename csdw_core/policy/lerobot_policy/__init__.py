"""The CSDW flow-matching policy as a LeRobot 0.6 policy plugin (``csdw_flow``).

LeRobot's ``--<field>.discover_packages_path=PKG`` imports ``PKG`` and all its
submodules before parsing the command line; importing this package registers
:class:`CsdwFlowConfig` under ``--policy.type=csdw_flow`` and teaches lerobot's
``make_sample_weighter`` the ``csdw`` / ``csdw_eq7`` weightings
(:mod:`csdw_core.policy.lerobot_weighter`)::

    lerobot-train --policy.discover_packages_path=csdw_core.policy.lerobot_policy \\
        --policy.type=csdw_flow ...
    lerobot-eval --policy.discover_packages_path=csdw_core.policy.lerobot_policy \\
        --policy.path=RUN_DIR/lerobot_policy --env.type=csdw \\
        --env.discover_packages_path=csdw_core.sim ...

Files follow LeRobot's layout: ``configuration_csdw_flow.py`` (config),
``modeling_csdw_flow.py`` (``CsdwFlowPolicy``, found by lerobot's naming
convention), ``processor_csdw_flow.py`` (``make_csdw_flow_pre_post_processors``),
and ``convert.py`` (a project run's ``policy/`` -> a ``from_pretrained`` directory).
"""

from csdw_core.policy.lerobot_policy.configuration_csdw_flow import CsdwFlowConfig
from csdw_core.policy.lerobot_weighter import patch_make_sample_weighter

patch_make_sample_weighter()

__all__ = ["CsdwFlowConfig"]
