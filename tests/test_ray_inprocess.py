"""A Ray started inside the command (``executor.address`` empty): ``cacto solve`` on it, the
caller's signal handlers kept (``ray.init`` installs its own SIGTERM handler), and the Ray
stopped with the pool. About 10 s (one Ray start); in its own module so that the two-node cluster
of test_ray_executor.py is not connected."""

from __future__ import annotations

import signal
from typing import Any

import numpy as np
import pytest

from cacto_cli.commands.solve import solve_from_config
from cacto_cli.config import load_config
from cacto_cli.to.ray_pool import RayPool
from cacto_cli.to.runner import OCPTask

DI = "plugins/double_integrator.yaml"


def test_a_ray_started_in_the_command_keeps_the_signal_handlers_and_stops_with_it() -> None:
    ray = pytest.importorskip("ray")
    if ray.is_initialized():
        pytest.skip("this process is connected to a Ray already")
    calls: list[int] = []

    def handler(signum: int, _frame: Any) -> None:
        calls.append(signum)

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        loaded = load_config(DI)
        with RayPool(loaded.problem_spec, 1, progress="off") as pool:
            assert ray.is_initialized() and signal.getsignal(signal.SIGTERM) is handler
            (result,) = pool.solve_all([OCPTask(np.array([10.0, 0.0, 0.0, 0.0]), loaded.system.horizon)])
        assert not ray.is_initialized()  # the pool's own Ray went with it
        assert result.success and result.value_gradient is not None
        local = solve_from_config(DI, "10,0,0,0")
        distributed = solve_from_config(DI, "10,0,0,0", overrides=["executor.kind=ray"])
        assert not ray.is_initialized()
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert distributed["total_cost"] == local["total_cost"] == result.total_cost
    assert (
        distributed["states"] == local["states"]
        and distributed["value_gradient_0"] == local["value_gradient_0"]
    )
