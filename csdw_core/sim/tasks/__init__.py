"""The benchmark's task folders (``<task>/``: task.toml, scene.xml, task.py, script.py).

The registry that loads them by name is :mod:`csdw_core.sim.registry`; shared
task pieces live beside the folders (``insertion.py``: the carriage, detent and
seat detectors of the two insertion tasks). Nothing here imports the env core
at package import, so the core can look tasks up without an import cycle.
"""
