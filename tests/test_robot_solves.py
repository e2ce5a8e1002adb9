"""Robot solves: `to.max_violation_factor` (the filter's bound on the dynamics violation, handed to
fatrop and IPOPT) and `to.rollout_retry` (a failed naive solve solved again from the zero-control
rollout, kept when it succeeds)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cacto_cli.config import LoadedConfig, load_config
from cacto_cli.problem import OptimalControlProblem
from cacto_cli.settings import to_settings
from cacto_cli.to.engine import TIMEOUT_STATUS, SolveResult, TrajectoryOptimizer
from cacto_cli.to.nlp import solver_options
from cacto_cli.to.rollout_retry import zero_control_rollout

REPO = Path(__file__).resolve().parents[1]
H = 20


@pytest.fixture(scope="module")
def di() -> LoadedConfig:
    return load_config(REPO / "plugins/double_integrator.yaml", [f"task.horizon={H}"])


def _problem(loaded: LoadedConfig) -> OptimalControlProblem:
    return OptimalControlProblem(loaded.system, loaded.cost)


@pytest.mark.parametrize("solver", ["fatrop", "ipopt"])
def test_violation_factor_reaches_the_solver_only_when_set(di: LoadedConfig, solver: str) -> None:
    problem = _problem(di)
    section = "fatrop" if solver == "fatrop" else "ipopt"
    default = solver_options(problem, to_settings({"solver": solver}), H, False, expand=True)
    # The default passes nothing, so the paper's systems build the very solver they always did.
    assert "theta_max_fact" not in default[section]
    tight = to_settings({"solver": solver, "max_violation_factor": 10.0})
    assert solver_options(problem, tight, H, False, expand=True)[section]["theta_max_fact"] == 10.0


def test_violation_factor_is_checked(di: LoadedConfig) -> None:
    with pytest.raises(Exception, match="max_violation_factor"):
        to_settings({"max_violation_factor": 0.5})


def test_zero_control_rollout_follows_the_dynamics(di: LoadedConfig) -> None:
    problem = _problem(di)
    x0 = np.array([1.0, -2.0, 0.5, 0.25])[: problem.n]
    guess = zero_control_rollout(problem, x0, H)
    assert guess is not None
    states, controls = guess
    assert states.shape == (H + 1, problem.n) and controls.shape == (H, problem.m)
    assert not controls.any()
    np.testing.assert_array_equal(states[0], x0)
    # The double integrator coasts: x_{t+1} = x_t + dt·v_t (semi-implicit Euler, zero acceleration).
    for t in range(H):
        step = problem.step(states[t][None, :], np.zeros((1, problem.m)))[0]
        np.testing.assert_allclose(states[t + 1], step, rtol=0, atol=1e-12)
    assert np.abs(states[-1] - x0).max() > 0  # it moved: not the naive guess


class _Recorder:
    """Stands in for ``_solve_from``: the first call fails (or times out), the next ones return
    ``retry_success``; records the decision vectors it was given."""

    def __init__(self, optimizer: TrajectoryOptimizer, first_status: str, retry_success: bool) -> None:
        self.optimizer, self.first_status, self.retry_success = optimizer, first_status, retry_success
        self.guesses: list[np.ndarray] = []

    def __call__(self, x_init: np.ndarray, horizon: int, w0: np.ndarray, lam: Any) -> SolveResult:
        self.guesses.append(w0.copy())
        states, controls = self.optimizer._split(w0, horizon)
        first = len(self.guesses) == 1
        ok = not first and self.retry_success
        return SolveResult(
            x_init=x_init,
            horizon=horizon,
            states=states,
            controls=controls,
            node_costs=np.zeros(horizon + 1),
            total_cost=float(len(self.guesses)),
            success=ok,
            status="Solve_Succeeded" if ok else (self.first_status if first else "fatrop_return_flag_4"),
            iterations=50,
            wall_time=0.5,
        )


def _patched(
    di: LoadedConfig, monkeypatch: pytest.MonkeyPatch, retry: bool, first_status: str, retry_success: bool
) -> tuple[TrajectoryOptimizer, _Recorder]:
    optimizer = TrajectoryOptimizer(_problem(di), {**di.data["to"], "rollout_retry": retry})
    recorder = _Recorder(optimizer, first_status, retry_success)
    monkeypatch.setattr(optimizer, "_solve_from", recorder)
    return optimizer, recorder


X0 = np.array([1.0, -2.0, 0.5, 0.25])


def test_failed_naive_solve_is_retried_from_the_rollout(
    di: LoadedConfig, monkeypatch: pytest.MonkeyPatch
) -> None:
    optimizer, recorder = _patched(di, monkeypatch, True, "fatrop_return_flag_4", True)
    x0 = X0[: optimizer.problem.n]
    result = optimizer.solve(x0, H)
    assert len(recorder.guesses) == 2
    guess = zero_control_rollout(optimizer.problem, x0, H)
    assert guess is not None
    np.testing.assert_array_equal(recorder.guesses[1], optimizer._warm_vector(x0, H, *guess))
    assert result.success and result.rollout_retry and result.total_cost == 2.0
    assert result.wall_time == pytest.approx(1.0)  # both solves


def test_first_result_kept_when_the_retry_fails_too(
    di: LoadedConfig, monkeypatch: pytest.MonkeyPatch
) -> None:
    optimizer, recorder = _patched(di, monkeypatch, True, "fatrop_return_flag_4", False)
    result = optimizer.solve(X0[: optimizer.problem.n], H)
    assert len(recorder.guesses) == 2
    assert not result.success and not result.rollout_retry
    assert result.status == "fatrop_return_flag_4" and result.total_cost == 1.0


@pytest.mark.parametrize(
    ("retry", "status", "warm"),
    [
        (False, "fatrop_return_flag_4", False),
        (True, TIMEOUT_STATUS, False),
        (True, "fatrop_return_flag_4", True),
    ],
    ids=["off", "timeout", "warm-started"],
)
def test_no_retry(
    di: LoadedConfig, monkeypatch: pytest.MonkeyPatch, retry: bool, status: str, warm: bool
) -> None:
    optimizer, recorder = _patched(di, monkeypatch, retry, status, True)
    x0 = X0[: optimizer.problem.n]
    controls = np.full((H, optimizer.problem.m), 0.1) if warm else None
    result = optimizer.solve(x0, H, None, controls)
    assert len(recorder.guesses) == 1
    assert not result.success and not result.rollout_retry


@pytest.mark.parametrize("solver", ["fatrop", "ipopt"])
def test_both_solvers_take_the_violation_factor(di: LoadedConfig, solver: str) -> None:
    """The option's name is one the solver knows (an unknown one fails the build) and a linear
    problem's optimum does not depend on it."""
    problem = _problem(di)
    x0 = X0[: problem.n]
    costs = []
    for factor in (1e4, 10.0):
        optimizer = TrajectoryOptimizer(
            problem, {**di.data["to"], "solver": solver, "max_violation_factor": factor}
        )
        optimizer.fork_guard = False
        result = optimizer.solve(x0, H)
        assert result.success, result.status
        costs.append(result.total_cost)
    assert costs[1] == pytest.approx(costs[0], rel=1e-6)


def test_a_phase_counts_the_arms_rescued_solve() -> None:
    """The 3-DOF arm's first seeded state (the trainer's draw) fails from the naive guess with the
    solvers' own filter bound (fatrop's line search fails); the rollout's retry solves it, in a TO
    worker as in-process, and the phase counts it."""
    from cacto_cli.to.runner import OCPTask, TOPool

    pytest.importorskip("pinocchio")
    overrides = ["to.codegen=false", "to.max_violation_factor=10000", "to.rollout_retry=false"]
    arm = load_config(REPO / "plugins/manipulator_3dof.yaml", overrides)
    system = arm.system
    x0 = np.random.default_rng(0).uniform(system.sampling_low, system.sampling_high, (1, system.n))[0]
    plain = TrajectoryOptimizer(_problem(arm), arm.data["to"])
    first = plain.solve(x0, system.horizon)
    assert not first.success and not first.rollout_retry
    arm = load_config(REPO / "plugins/manipulator_3dof.yaml", [*overrides[:2], "to.rollout_retry=true"])
    with TOPool(arm.problem_spec, 1, progress="off") as pool:
        (result,) = pool.solve_all([OCPTask(x0, system.horizon)])
        stats = pool.last_phase
    assert result.success and result.rollout_retry, result.status
    assert np.all(np.abs(result.controls) <= np.asarray(system.control_max) * (1 + 1e-6))  # to the tolerance
    assert stats.rollout_retries == 1 and stats.solved == 1
