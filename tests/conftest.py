import os

import pytest
import torch

# Two threads (the CPU this suite is sized for), or what OMP_NUM_THREADS asks for (1 beside another job).
torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS") or max(1, min(2, os.cpu_count() or 1))))

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHARED = os.path.join(os.path.dirname(REPO), "shared")


@pytest.fixture
def repo_root() -> str:
    return REPO


@pytest.fixture
def write_yaml(tmp_path):
    """Write a YAML text to a file in tmp_path and return its path."""

    def _write(text: str, name: str = "cfg.yaml") -> str:
        path = tmp_path / name
        path.write_text(text)
        return str(path)

    return _write


class _NoOtherLoad:
    """The stop check's view of other processes on a quiet machine: none (the suite's runs must not wait on
    whatever else the machine runs; tests/test_confirmation.py checks the busy path itself)."""

    share = 0.0

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return None


@pytest.fixture(autouse=True)
def _quiet_stop_checks(monkeypatch):
    import netadapt.pruning.confirmation

    monkeypatch.setattr(netadapt.pruning.confirmation, "OtherLoad", _NoOtherLoad)
