"""Shared test settings."""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import matplotlib
import pytest
import torch
from fake_plugins import TO_FAULTS_SOURCE, write_distribution

from cacto_cli import plugins

# Small networks on a shared 2-core machine: one intra-op thread is faster and never oversubscribes.
torch.set_num_threads(1)
matplotlib.use("Agg")
os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture
def faults(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Callable[[str], None]]:
    """The fault-injecting test plugin (fake_plugins.TO_FAULTS_SOURCE) on sys.path and on the TO
    workers' PYTHONPATH; returns a setter for CACTO_TEST_TO_FAULT."""
    root = write_distribution(
        tmp_path / "faults",
        TO_FAULTS_SOURCE,
        dist="to_faults",
        module="to_faults_plugin",
        entry_name="faults",
    )
    monkeypatch.syspath_prepend(str(root))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(root), os.environ.get("PYTHONPATH", "")]))
    plugins.clear_registry_cache()
    yield lambda fault: monkeypatch.setenv("CACTO_TEST_TO_FAULT", fault)
    plugins.clear_registry_cache()
    sys.modules.pop("to_faults_plugin", None)


@pytest.fixture
def pendulum_plugin(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """The example pendulum plugin of this repository (not an installed copy) registered; yields
    its configuration file."""
    repo = Path(__file__).resolve().parents[1]
    monkeypatch.syspath_prepend(str(repo / "examples" / "plugin-pendulum"))
    for name in [m for m in sys.modules if m.startswith("cacto_pendulum")]:  # an installed copy
        monkeypatch.delitem(sys.modules, name)
    root = write_distribution(
        tmp_path / "pendulum-dist",
        None,
        dist="cacto_pendulum",
        module="x",
        entry_name="pendulum",
        entry_value="cacto_pendulum.plugin",
    )
    monkeypatch.syspath_prepend(str(root))
    plugins.clear_registry_cache()
    yield repo / "examples" / "plugin-pendulum" / "pendulum.yaml"
    plugins.clear_registry_cache()
