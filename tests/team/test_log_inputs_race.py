"""Two runs logging one dataset at once: the loser's unique-key violation is retried.

Seen on the team stack (MLflow server on Postgres): two flow runs of one config
logged ``package_transfer-demos`` with the same digest in the same second and one
failed with ``psycopg.errors.UniqueViolation ... "dataset_pk"``.
"""

from __future__ import annotations

import pytest
from mlflow.exceptions import MlflowException

from flows.tracking import log_inputs


class _Client:
    def __init__(self, errors: list[Exception]) -> None:
        self.errors = errors
        self.calls = 0

    def log_inputs(self, run_id, datasets):
        self.calls += 1
        if self.errors:
            raise self.errors.pop(0)


def test_a_duplicate_dataset_insert_is_retried_until_the_row_exists():
    race = MlflowException(
        'BAD_REQUEST: (psycopg.errors.UniqueViolation) duplicate key value violates unique constraint "dataset_pk"'
    )
    client = _Client([race])
    log_inputs(client, "run", [])
    assert client.calls == 2


def test_other_errors_and_a_lasting_violation_are_raised():
    client = _Client([MlflowException("RESOURCE_DOES_NOT_EXIST: run 'x' not found")])
    with pytest.raises(MlflowException, match="not found"):
        log_inputs(client, "run", [])
    assert client.calls == 1
    lasting = [MlflowException("UNIQUE constraint failed: datasets") for _ in range(4)]
    client = _Client(lasting)
    with pytest.raises(MlflowException, match="UNIQUE"):
        log_inputs(client, "run", [], attempts=4)
    assert client.calls == 4


def test_a_racing_alias_upsert_is_retried():
    from flows.tracking import retry_duplicate

    calls = []

    def set_alias(name, alias, version):
        calls.append((name, alias, version))
        if len(calls) == 1:
            raise MlflowException(
                'duplicate key value violates unique constraint "registered_model_alias_pk"'
            )

    retry_duplicate(set_alias, "csdw-package_transfer", "best", 2)
    assert calls == [("csdw-package_transfer", "best", 2)] * 2
