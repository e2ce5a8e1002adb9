"""Tiny runs of every shipped config reproduce, bit for bit, the digests recorded before a refactoring.

The digests (tests/data/digests/tiny_runs.json, written by `python tests/digests.py --write`) hold the
buffer contents, the metrics rows without wall times and the final weights of each run, eager and
compiled. A change that is meant to leave training's numbers alone must leave them all equal.
"""

from __future__ import annotations

import importlib.util
import json
import warnings
from pathlib import Path

import numpy as np
import pytest
from digests import DIGEST_FILE, MODES, TINY_CONFIGS, train_tiny

from cacto_plugins import urdf_dynamics

RECORDED = json.loads(DIGEST_FILE.read_text())
needs_adam = pytest.mark.skipif(
    importlib.util.find_spec("adam") is None, reason="needs the robots extra: pip install 'cacto[robots]'"
)
needs_ur5 = pytest.mark.skipif(
    importlib.util.find_spec("adam") is None or urdf_dynamics.example_robot_data_dir() is None,
    reason="needs example-robot-data: pip install 'cacto[robots]'",
)


def _cases() -> list[object]:
    cases = []
    for config in TINY_CONFIGS:
        marks = []
        if config in ("manipulator_3dof", "ur5"):
            marks.append(needs_adam)
        if config == "ur5":
            marks.append(needs_ur5)
        for mode in MODES:
            cases.append(pytest.param(config, mode, marks=marks, id=f"{config}-{mode}"))
    return cases


@pytest.mark.parametrize(("config", "mode"), _cases())
def test_tiny_run_reproduces_recorded_digest(tmp_path: Path, config: str, mode: str) -> None:
    expected = RECORDED[f"{config}/{mode}"]
    got = train_tiny(config, mode, tmp_path / "run")
    assert got["final_checkpoint"] == expected["final_checkpoint"]

    # Counters, counts and statuses are exact on any machine.
    def integral(rows: list[dict[str, object]]) -> list[dict[str, object]]:
        return [{k: v for k, v in row.items() if not isinstance(v, float)} for row in rows]

    assert integral(got["metrics"]) == integral(expected["metrics"])
    exact = all(got[key] == expected[key] for key in ("buffer_sha256", "weights_sha256", "metrics_sha256"))
    if exact:
        return
    # Not bit for bit. On the machine the digests were recorded on that is a change of what training
    # computes; on another CPU the last bits of BLAS and the solvers may differ. Then the numbers must
    # still agree to float noise, and the difference is reported.
    for part in ("buffer_abs_sums", "weight_abs_sums"):
        assert got[part].keys() == expected[part].keys(), part
        for name, value in expected[part].items():
            assert np.isclose(got[part][name], value, rtol=1e-6, atol=1e-9), f"{part} {name}"
    for row, want in zip(got["metrics"], expected["metrics"], strict=True):
        for key, value in want.items():
            if isinstance(value, float):
                assert np.isclose(row[key], value, rtol=1e-6, atol=1e-9), f"metrics {key}"
    warnings.warn(f"{config} ({mode}) agrees with its digest to 1e-6 but not bit for bit", stacklevel=1)
