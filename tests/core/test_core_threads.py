"""The one thread policy (csdw_core/threads.py, issue 16)."""

from __future__ import annotations

import pytest

from csdw_core import threads
from csdw_core.errors import ConfigError


@pytest.fixture
def cores(monkeypatch):
    monkeypatch.delenv(threads.THREADS_ENV, raising=False)

    def set_cores(n: int) -> None:
        monkeypatch.setattr(threads, "available_cores", lambda: n)

    return set_cores


@pytest.mark.parametrize(
    ("n_cores", "workers", "want"),
    [(1, 1, 1), (2, 1, 1), (3, 1, 3), (16, 1, 16), (16, 4, 4), (16, 8, 1), (4, 2, 1)],
)
def test_default_is_one_thread_at_two_cores_per_worker_or_fewer(cores, n_cores, workers, want):
    cores(n_cores)
    assert threads.resolve_threads(workers=workers) == want


def test_explicit_value_beats_environment_beats_default(cores, monkeypatch):
    cores(2)
    monkeypatch.setenv(threads.THREADS_ENV, "3")
    assert threads.resolve_threads() == 3
    assert threads.resolve_threads(2) == 2
    for bad in ("0", "-1", "two"):
        monkeypatch.setenv(threads.THREADS_ENV, bad)
        with pytest.raises(ConfigError, match=threads.THREADS_ENV):
            threads.resolve_threads()
    with pytest.raises(ConfigError, match="threads must be >= 1"):
        threads.resolve_threads(0)


def test_trainer_and_evaluation_use_the_policy(cores, monkeypatch):
    torch = pytest.importorskip("torch")
    from csdw_core import evaluate
    from csdw_core.evaluate import default_workers
    from csdw_core.policy.configuration import TrainConfig
    from csdw_core.policy.trainer import _torch_settings

    before = torch.get_num_threads()
    cores(2)
    with _torch_settings(TrainConfig()):
        assert torch.get_num_threads() == 1
    with _torch_settings(TrainConfig(num_threads=2)):
        assert torch.get_num_threads() == 2
    assert torch.get_num_threads() == before
    monkeypatch.setattr(evaluate, "available_cores", lambda: 2)
    assert [default_workers(t) for t in (1, 7, 8, 32)] == [1, 1, 2, 2]
