"""CSDW: Command-State Discrepancy Weighting for robot imitation learning.

The numerical core (calibration, scoring, labels, policy) imports no
orchestration or tracking framework: only ``flows/`` imports Prefect and MLflow.
"""

__version__ = "0.1.0"
