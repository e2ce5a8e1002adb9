"""Multiple-shooting trajectory optimization over CasADi ``nlpsol`` (IPOPT with MUMPS, or fatrop).

The NLP for a horizon H has the decision vector w = [x_0, u_0, x_1, u_1, …, x_{H-1}, u_{H-1}, x_H]
(stage-interleaved, which fatrop's structure detection needs and IPOPT does not mind), the initial
state as the parameter p, and the equality constraints

    g = [x_0 − p, x_1 − f(x_0, u_0), …, x_H − f(x_{H-1}, u_{H-1})] = 0.

The objective and constraints are written with ``Function.map`` so the expression graph has a fixed
size whatever H, then expanded to SX (``expand``) because SX callbacks are about twice as fast as MX
ones inside the solver. One solver is built per horizon on first use and kept in a least-recently
used cache within ``to.solver_cache_mb`` (:mod:`cacto_cli.to.solver_cache`); a solve only copies the
warm start into preallocated arrays.

Multiplier sign convention: CasADi reports ``lam_g`` for the Lagrangian L = J + lam_gᵀ g. With the
constraint written as x_0 − p (not p − x_0), the sensitivity of the optimal cost is
dJ*/dp = ∂L/∂p = −lam_g[0:n], so V_x(0) = −λ_0 and, at every node, V_x(t) = −λ_t where λ_t is the
multiplier of the constraint whose left-hand side is x_t (the costate, up to sign).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from cacto_cli.errors import UserInputError, WarmStartError
from cacto_cli.problem import OptimalControlProblem, rollout_naive
from cacto_cli.settings import TOSettings, to_settings
from cacto_cli.to.bounded import call_bounded, fork_available, in_bounded_worker
from cacto_cli.to.nlp import StageFunctions, build_nlpsol, solver_options
from cacto_cli.to.rollout_retry import wants_rollout_retry, zero_control_rollout
from cacto_cli.to.solver_cache import SolverCache, resident_bytes
from cacto_cli.to.stationary import improves, perturbed_controls, stopped_at_start

# The status of a solve stopped at ``to.max_seconds``, in-process or by a pool (to/tasks.py uses it).
TIMEOUT_STATUS = "timeout"
# IPOPT's own stop at its ``max_wall_time`` (set to ``to.max_seconds``), reported as TIMEOUT_STATUS.
IPOPT_TIMEOUT = "Maximum_WallTime_Exceeded"
# IPOPT's successful return statuses; anything else (max_iter, restoration failure, ...) is a failure.
IPOPT_SUCCESS = frozenset({"Solve_Succeeded", "Solved_To_Acceptable_Level"})
FATROP_STATUS = {0: "Solve_Succeeded", 2: "Solved_To_Acceptable_Level"}


@dataclass
class SolveResult:
    """One TO solve. ``node_costs`` has the H running costs and the terminal cost last (H+1 values)."""

    x_init: np.ndarray
    horizon: int
    states: np.ndarray
    controls: np.ndarray
    node_costs: np.ndarray
    total_cost: float
    success: bool
    status: str
    iterations: int
    wall_time: float
    multipliers: np.ndarray | None = None
    message: str = ""
    value_gradient: np.ndarray | None = field(default=None)
    value_gradient_time: float = 0.0  # seconds of the DDP backward pass, when it ran
    point: int | None = None  # the task's point id (OCPTask.point), set by the TO pool
    build_time: float = 0.0  # seconds spent building this horizon's solver (0 when it was cached)
    # Set by the TO pool: the task's warm start was rejected as diverged (and replaced or failed),
    # the result is a solve from the naive warm start after the first attempt failed (whose status
    # is kept), what the solver printed, and a diagnosis of non-finite values.
    diverged_warm_start: bool = False
    fallback: bool = False
    first_status: str = ""
    solver_output: str = ""
    diagnosis: str = ""
    # The naive guess was stationary (0 or 1 iterations) and the solve was tried again from a seeded
    # perturbation of the controls (``stationary_check``); ``stationary_retry``: that solve was kept,
    # its cost lower than the stationary point's.
    stationary_check: bool = False
    stationary_retry: bool = False
    # The naive solve failed and its retry from the zero-control rollout (``to.rollout_retry``) succeeded.
    rollout_retry: bool = False


@dataclass
class _Solver:
    """A built solver with the arrays that stay the same between calls for its horizon."""

    function: ca.Function
    lbx: np.ndarray
    ubx: np.ndarray
    zeros_g: np.ndarray
    zeros_x: np.ndarray
    build_time: float


class TrajectoryOptimizer:
    """Solves the OCP from any initial state for any horizon, with one cached solver per horizon.

    ``to_options``: the ``to:`` settings, or a partial mapping of them (checked like a config).

    Every solve stops at ``to.max_seconds`` with status ``timeout``: IPOPT by its own wall-time
    limit, fatrop (which has none) by solving in a forked child that is killed at the limit. A TO
    pool worker, which its parent already ends at the limit, solves fatrop in its own process;
    ``fork_guard`` (None: decided so) overrides that choice.
    """

    fork_guard: bool | None = None

    def __init__(
        self, problem: OptimalControlProblem, to_options: TOSettings | Mapping[str, Any] | None = None
    ) -> None:
        self.problem = problem
        # ``auto`` limits (measured in training) are numbers by now, or the first phase's generous ones.
        self.options = to_settings(to_options).with_limits()
        self.solvers: SolverCache[_Solver] = SolverCache(self.options.solver_cache_mb * 2**20)
        # Compiled once per optimizer (to.codegen): the stage's functions do not depend on the horizon.
        self.stage: StageFunctions | None = None

    def prepare(self) -> None:
        """Compile the stage functions and the derivatives the solver takes (``to.codegen``) now,
        so no solve pays for it: a TO worker does this before it says it is ready."""
        if self.options.codegen != "false" and self.stage is None:
            self._build(1, False)

    @property
    def cached_horizons(self) -> list[int]:
        """Horizons with a built solver."""
        return sorted({key[0] for key in self.solvers})  # type: ignore[index]

    def _key(self, horizon: int, warm_multipliers: bool) -> tuple[int, bool]:
        # IPOPT reads initial multipliers only with ``warm_start_init_point``, which otherwise makes
        # the start worse (zero duals instead of least-squares ones), hence a separate solver for it.
        return horizon, warm_multipliers and self.options.solver == "ipopt"

    def solver_for(self, horizon: int, warm_multipliers: bool = False) -> _Solver:
        """The solver for horizon H, built on first use (and cached within ``to.solver_cache_mb``)."""
        key = self._key(horizon, warm_multipliers)
        solver = self.solvers.get(key)
        if solver is None:
            before = resident_bytes()
            solver = self._build(*key)
            self._charge(key, solver, before)
        return solver

    def _charge(self, key: tuple[int, bool], solver: _Solver, before: int | None) -> None:
        """Cache a new solver, charged the resident memory the process gained since ``before``."""
        after = resident_bytes()
        measured = None if before is None or after is None else after - before
        self.solvers.put(key, solver, self.solvers.estimate(measured, key[0]))

    def _build(self, horizon: int, warm_multipliers: bool) -> _Solver:
        start = time.perf_counter()
        problem, opts = self.problem, self.options
        n, m, h = problem.n, problem.m, horizon

        def nlp_for(stage: StageFunctions) -> tuple[dict[str, Any], dict[str, Any]]:
            stages = ca.MX.sym("w", n + m, h)
            x_last = ca.MX.sym("x_H", n)
            x_init = ca.MX.sym("x_init", n)
            xs, us = stages[:n, :], stages[n:, :]
            successors = ca.horzcat(xs[:, 1:], x_last)
            defects = successors - stage.dynamics(h)(xs, us)
            g = ca.vertcat(xs[:, 0] - x_init, ca.vec(defects))
            objective = ca.sum2(stage.running_cost(h)(xs, us)) + stage.terminal_cost(x_last)
            nlp = {"x": ca.vertcat(ca.vec(stages), x_last), "p": x_init, "f": objective, "g": g}
            return nlp, solver_options(problem, opts, h, warm_multipliers, expand=not stage.compiled)

        function, self.stage = build_nlpsol(f"to_h{h}", opts, problem, nlp_for, self.stage)
        size = (n + m) * h + n
        lbx = np.full(size, -np.inf)
        ubx = np.full(size, np.inf)
        if opts.control_bounds == "hard":
            u_max = np.asarray(problem.system.control_max, dtype=float)
            stage_view = lbx[: (n + m) * h].reshape(h, n + m)
            stage_view[:, n:] = -u_max
            ubx[: (n + m) * h].reshape(h, n + m)[:, n:] = u_max
        zeros_g = np.zeros((h + 1) * n)
        return _Solver(function, lbx, ubx, zeros_g, np.zeros(size), time.perf_counter() - start)

    def _warm_vector(self, x_init: np.ndarray, horizon: int, states: Any, controls: Any) -> np.ndarray:
        n, m = self.problem.n, self.problem.m
        naive_states, naive_controls = rollout_naive(x_init, horizon, m)
        states = naive_states if states is None else np.asarray(states, dtype=float)
        controls = naive_controls if controls is None else np.asarray(controls, dtype=float)
        if states.shape != (horizon + 1, n):
            raise WarmStartError(
                f"warm-start states must have shape ({horizon + 1}, {n}), got {states.shape}"
            )
        if controls.shape != (horizon, m):
            raise WarmStartError(
                f"warm-start controls must have shape ({horizon}, {m}), got {controls.shape}"
            )
        for label, array in (("states", states), ("controls", controls)):
            bad = ~np.isfinite(array)
            if bad.any():
                node = int(np.argwhere(bad)[0][0])
                raise WarmStartError(
                    f"warm-start {label} are not finite (NaN or inf, first at node {node}); "
                    "refusing to start TO from them"
                )
        w0 = np.empty((n + m) * horizon + n)
        stage_view = w0[: (n + m) * horizon].reshape(horizon, n + m)
        stage_view[:, :n] = states[:-1]
        stage_view[:, n:] = controls
        w0[(n + m) * horizon :] = states[-1]
        return w0

    def solve(
        self,
        x_init: Any,
        horizon: int,
        warm_states: Any = None,
        warm_controls: Any = None,
        warm_multipliers: Any = None,
    ) -> SolveResult:
        """Solve from ``x_init`` over ``horizon`` steps; failures come back as ``success=False``.

        Missing warm-start pieces are naive (states x_init, controls 0). ``warm_multipliers`` is an
        (H+1, n) array of constraint multipliers in this module's convention (e.g. a previous
        result's ``multipliers``); IPOPT starts from them, fatrop (no such option) ignores them. Bad
        shapes or non-finite values of the warm start raise WarmStartError before solving.

        With ``to.stationary_retry``, a solve from the naive warm start that succeeds after 0 or 1
        iterations is solved again from the naive states and seeded perturbed controls
        (:func:`perturbed_controls`); the retry is kept when its cost is strictly lower
        (``stationary_retry``), else the first result is (``stationary_check`` on either).
        """
        n = self.problem.n
        x_init = np.asarray(x_init, dtype=float).reshape(-1)
        if x_init.shape != (n,):
            raise UserInputError(f"initial state must have {n} components, got {x_init.size}")
        if not np.all(np.isfinite(x_init)):
            raise UserInputError(f"initial state is not finite: {x_init.tolist()}")
        if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 1:
            raise UserInputError(f"horizon must be a positive integer, got {horizon!r}")
        horizon = int(horizon)
        w0 = self._warm_vector(x_init, horizon, warm_states, warm_controls)
        lam_g0: np.ndarray | None = None
        if warm_multipliers is not None:
            lam_g0 = np.asarray(warm_multipliers, dtype=float)
            if lam_g0.shape != (horizon + 1, n):
                raise WarmStartError(
                    f"warm-start multipliers must have shape ({horizon + 1}, {n}), got {lam_g0.shape}"
                )
            if not np.all(np.isfinite(lam_g0)):
                raise WarmStartError("warm-start multipliers are not finite (NaN or inf)")
            lam_g0 = lam_g0.reshape(-1)
        result = self._solve_from(x_init, horizon, w0, lam_g0)
        naive = warm_states is None and warm_controls is None and lam_g0 is None
        if naive and self._stationary(result):
            result = self._retry_perturbed(x_init, horizon, result)
        timed_out = result.status == TIMEOUT_STATUS
        if wants_rollout_retry(self.options.rollout_retry, naive, result.success, timed_out):
            result = self._retry_rollout(x_init, horizon, result)
        return result

    def _retry_rollout(self, x_init: np.ndarray, horizon: int, first: SolveResult) -> SolveResult:
        """A solve from the zero-control rollout, kept when it succeeds (else ``first`` is)."""
        guess = zero_control_rollout(self.problem, x_init, horizon)
        if guess is None:
            return first
        retry = self._solve_from(x_init, horizon, self._warm_vector(x_init, horizon, *guess), None)
        kept = retry if retry.success else first
        kept.rollout_retry = retry.success
        kept.wall_time = first.wall_time + retry.wall_time  # what the problem cost, both solves
        kept.build_time = first.build_time
        return kept

    def _stationary(self, result: SolveResult) -> bool:
        """Whether a naive-warm-started result stopped where it started (and the retry is on)."""
        return self.options.stationary_retry and stopped_at_start(result.success, result.iterations)

    def _retry_perturbed(self, x_init: np.ndarray, horizon: int, first: SolveResult) -> SolveResult:
        """The better of ``first`` and a solve from the naive states with perturbed controls."""
        naive_states, _ = rollout_naive(x_init, horizon, self.problem.m)
        controls = perturbed_controls(x_init, horizon, self.problem.system.control_max)
        w0 = self._warm_vector(x_init, horizon, naive_states, controls)
        retry = self._solve_from(x_init, horizon, w0, None)
        better = improves(first.total_cost, retry.total_cost, retry.success)
        kept = retry if better else first
        kept.stationary_check = True
        kept.stationary_retry = better
        kept.wall_time = first.wall_time + retry.wall_time  # what the problem cost, both solves
        kept.build_time = first.build_time
        return kept

    def _solve_from(
        self, x_init: np.ndarray, horizon: int, w0: np.ndarray, lam_g0: np.ndarray | None
    ) -> SolveResult:
        """One solver call from the decision vector ``w0`` (and multipliers, IPOPT only)."""
        key = self._key(horizon, lam_g0 is not None)
        solver = self.solvers.get(key)
        built, before = solver is None, None
        if solver is None:
            # Charged after its first solve, which allocates the solver's workspace.
            before = resident_bytes()
            solver = self._build(*key)
        lam = lam_g0 if lam_g0 is not None and self.options.solver == "ipopt" else solver.zeros_g
        zeros_g = solver.zeros_g

        def call() -> Any:
            # Positional inputs (x0, p, lbx, ubx, lbg, ubg, lam_x0, lam_g0): no dict per call.
            return solver.function(w0, x_init, solver.lbx, solver.ubx, zeros_g, zeros_g, solver.zeros_x, lam)

        start = time.perf_counter()
        try:
            outputs: tuple[Any, Any, Mapping[str, Any]] | None
            if self._forks():
                bounded = call_bounded(call, solver.function.stats, (0, 4), self.options.seconds_limit)
                outputs = None if bounded is None else (bounded[0][0], bounded[0][1], bounded[1])
            else:
                out = call()
                outputs = out[0], out[4], solver.function.stats()
        except RuntimeError as exc:  # an evaluation error inside CasADi; a failed solve, not a crash
            result = self._failure(x_init, horizon, w0, time.perf_counter() - start, str(exc))
        else:
            wall = time.perf_counter() - start
            if outputs is None:
                result = self._timeout(x_init, horizon, w0, wall)
            else:
                w_out, lam_g, stats = outputs
                result = self._result(x_init, horizon, w_out, lam_g, stats, wall)
        if built:
            result.build_time = solver.build_time
            self._charge(key, solver, before)
        return result

    def _forks(self) -> bool:
        """Whether a solve runs in a forked child to hold ``to.max_seconds`` (fatrop only)."""
        if self.options.solver != "fatrop" or not fork_available():
            return False
        return not in_bounded_worker() if self.fork_guard is None else self.fork_guard

    def _timeout(self, x_init: np.ndarray, horizon: int, w0: np.ndarray, wall: float) -> SolveResult:
        limit = self.options.seconds_limit
        result = self._failure(x_init, horizon, w0, wall, f"the solve ran past to.max_seconds = {limit:g} s")
        result.status = TIMEOUT_STATUS
        return result

    def _split(self, w: np.ndarray, horizon: int) -> tuple[np.ndarray, np.ndarray]:
        n, m = self.problem.n, self.problem.m
        stage_view = w[: (n + m) * horizon].reshape(horizon, n + m)
        states = np.vstack([stage_view[:, :n], w[(n + m) * horizon :][None, :]])
        return states, np.array(stage_view[:, n:])

    def _status(self, stats: Mapping[str, Any]) -> tuple[str, bool]:
        raw = stats.get("return_status", "unknown")
        if self.options.solver == "ipopt":
            if raw == IPOPT_TIMEOUT:
                return TIMEOUT_STATUS, False
            return str(raw), str(raw) in IPOPT_SUCCESS
        # fatrop's return flag: 0 converged, 1 iteration limit or failed line search, 2 stopped after
        # acceptable_iter iterations below tol_acceptable (IPOPT's Solved_To_Acceptable_Level).
        flag = int(stats.get("fatrop", {}).get("return_flag", -1))
        if flag in FATROP_STATUS:
            return FATROP_STATUS[flag], True
        if flag == 1 and self._hit_max_iter(stats):
            return "Maximum_Iterations_Exceeded", False
        return f"fatrop_return_flag_{flag}", False

    def _hit_max_iter(self, stats: Mapping[str, Any]) -> bool:
        return int(stats.get("iter_count", 0)) >= self.options.iteration_limit

    def _result(
        self,
        x_init: np.ndarray,
        horizon: int,
        w_out: Any,
        lam_g: Any,
        stats: Mapping[str, Any],
        wall: float,
    ) -> SolveResult:
        n = self.problem.n
        w = np.asarray(w_out).reshape(-1)
        states, controls = self._split(w, horizon)
        multipliers = np.asarray(lam_g).reshape(horizon + 1, n)
        status, ok = self._status(stats)
        iterations = int(stats.get("iter_count", -1))
        message = ""
        finite = bool(np.all(np.isfinite(w)) and np.all(np.isfinite(multipliers)))
        node_costs = (
            self.problem.trajectory_costs(states, controls) if finite else np.full(horizon + 1, np.nan)
        )
        total = float(node_costs.sum())
        if not (finite and math.isfinite(total)):
            ok, message = False, "non-finite solution"
        elif status == TIMEOUT_STATUS:
            message = f"the solve ran past to.max_seconds = {self.options.seconds_limit:g} s"
        elif not ok:
            message = f"solver returned {status}"
        return SolveResult(
            x_init=x_init,
            horizon=horizon,
            states=states,
            controls=controls,
            node_costs=node_costs,
            total_cost=total,
            success=ok,
            status=status,
            iterations=iterations,
            wall_time=wall,
            multipliers=multipliers if finite else None,
            message=message,
        )

    def _failure(
        self, x_init: np.ndarray, horizon: int, w0: np.ndarray, wall: float, why: str
    ) -> SolveResult:
        states, controls = self._split(w0, horizon)
        return SolveResult(
            x_init=x_init,
            horizon=horizon,
            states=states,
            controls=controls,
            node_costs=np.full(horizon + 1, np.nan),
            total_cost=math.nan,
            success=False,
            status="Error_In_Evaluation",
            iterations=0,
            wall_time=wall,
            multipliers=None,
            message=" ".join(why.split())[:300],
        )


def solve_ocp(
    problem: OptimalControlProblem,
    to_options: TOSettings | Mapping[str, Any] | None,
    x_init: Any,
    horizon: int,
    warm_states: Any = None,
    warm_controls: Any = None,
) -> SolveResult:
    """One solve with a throwaway optimizer (use TrajectoryOptimizer directly to reuse solvers)."""
    return TrajectoryOptimizer(problem, to_options).solve(x_init, horizon, warm_states, warm_controls)
