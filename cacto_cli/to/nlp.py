"""The NLP of a horizon as CasADi builds it: the solver's options, its Hessian (``to.hessian``) and
the stage functions it is made of, interpreted or compiled (``to.codegen``).

:mod:`cacto_cli.to.engine` writes the multiple-shooting NLP over a :class:`StageFunctions` and
solves it; this module decides what that NLP's functions are and how the solver is set up.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import casadi as ca

from cacto_cli.errors import UserInputError
from cacto_cli.problem import OptimalControlProblem
from cacto_cli.settings import TOSettings
from cacto_cli.to import codegen

# IPOPT's and fatrop's own theta_max_fact: passed only when to.max_violation_factor differs, so the
# default builds the very solver it always did.
DEFAULT_VIOLATION_FACTOR = 1e4


def solver_options(
    problem: OptimalControlProblem, opts: TOSettings, h: int, warm_multipliers: bool, expand: bool
) -> dict[str, Any]:
    """``nlpsol`` options of horizon ``h``: the solver's tolerances and limits, its Hessian
    (``to.hessian``), fatrop's structure; ``expand``: to SX (interpreted functions)."""
    n = problem.n
    # Expanded to SX, the interpreted functions run about twice as fast as MX ones; compiled
    # stage functions are called over the horizon as they are.
    settings: dict[str, Any] = {"print_time": False, "expand": expand}
    if opts.solver == "ipopt":
        settings["ipopt"] = {
            "sb": "yes",
            "print_level": opts.print_level,
            "tol": opts.tol,
            "acceptable_tol": opts.acceptable_tol,
            "max_iter": opts.iteration_limit,
            "linear_solver": "mumps",
            "max_wall_time": opts.seconds_limit,
        }
        if warm_multipliers:
            settings["ipopt"]["warm_start_init_point"] = "yes"
        if not opts.watchdog:
            settings["ipopt"]["watchdog_shortened_iter_trigger"] = 0
        if opts.hessian == "limited-memory":
            settings["ipopt"]["hessian_approximation"] = "limited-memory"
        elif opts.hessian == "gauss-newton":
            settings["hess_lag"] = cost_hessian(problem, h)
        if opts.max_violation_factor != DEFAULT_VIOLATION_FACTOR:
            settings["ipopt"]["theta_max_fact"] = opts.max_violation_factor
    else:
        if opts.hessian != "exact":  # also checked when a configuration is loaded
            raise UserInputError(f"to.hessian: {opts.hessian} needs to.solver: ipopt (got fatrop)")
        settings["structure_detection"] = "auto"
        settings["equality"] = [True] * ((h + 1) * n)
        # fatrop in the CasADi wheel names IPOPT's acceptable_tol "tol_acceptable"; it has no
        # option to read initial multipliers.
        settings["fatrop"] = {
            "print_level": opts.print_level,
            "tol": opts.tol,
            "tol_acceptable": opts.acceptable_tol,
            "max_iter": opts.iteration_limit,
        }
        if not opts.watchdog:
            # fatrop's watchdog takes up to 3 full steps without a line search; from a diverging
            # iterate (controls ~1e5 x control_max) the next search direction's inertia correction,
            # which fatrop does not bound (IPOPT stops at max_hessian_perturbation), never returned.
            settings["fatrop"]["watchdog_shortened_iter_trigger"] = 0
        if opts.max_violation_factor != DEFAULT_VIOLATION_FACTOR:
            settings["fatrop"]["theta_max_fact"] = opts.max_violation_factor
    return settings


def cost_hessian(problem: OptimalControlProblem, horizon: int) -> ca.Function:
    """IPOPT's ``hess_lag`` without the constraints' curvature: σ·∇²J only (upper triangle).

    Dropping the multipliers' term λᵀ∇²f is the Gauss–Newton step of multiple shooting (what DDP's
    Gauss–Newton variants do): it removes the second derivatives of the dynamics, most of an
    iteration's cost on a robot, at the price of linear rather than quadratic convergence near a
    solution where the multipliers are large.
    """
    n, m, h = problem.n, problem.m, horizon
    x, u = ca.SX.sym("x", n), ca.SX.sym("u", m)
    z = ca.vertcat(x, u)
    stage = ca.Function("stage_hessian", [x, u], [ca.hessian(problem.running_cost(x, u), z)[0]]).map(h)
    x_last = ca.SX.sym("x_H", n)
    terminal = ca.hessian(problem.terminal_cost(x_last), x_last)[0]
    w = ca.SX.sym("w", (n + m) * h + n)
    stages = ca.reshape(w[: (n + m) * h], n + m, h)
    blocks = stage(stages[:n, :], stages[n:, :])
    sigma = ca.SX.sym("lam_f")
    pieces = [blocks[:, k * (n + m) : (k + 1) * (n + m)] for k in range(h)]
    hessian = ca.diagcat(*pieces, ca.substitute(terminal, x_last, w[(n + m) * h :]))
    inputs = [w, ca.SX.sym("p", n), sigma, ca.SX.sym("lam_g", (h + 1) * n)]
    return ca.Function(
        "nlp_hess_l",
        inputs,
        [ca.triu(sigma * hessian)],
        ["x", "p", "lam_f", "lam_g"],
        ["triu_hess_gamma_x_x"],
    )


_warned: set[str] = set()


def _warn_once(text: str) -> None:
    if text not in _warned:
        _warned.add(text)
        print(f"warning: {text}", file=sys.stderr)


@dataclass(frozen=True)
class StageFunctions:
    """The per-stage functions an NLP is built from, each mapped over the horizon on request."""

    problem: OptimalControlProblem
    terminal_cost: ca.Function
    compiled_dynamics: ca.Function | None = None  # None: the problem's interpreted functions
    compiled_running: ca.Function | None = None

    @property
    def compiled(self) -> bool:
        return self.compiled_dynamics is not None

    def dynamics(self, horizon: int) -> ca.Function:
        if self.compiled_dynamics is None:
            return self.problem.mapped("dynamics", horizon)
        return self.compiled_dynamics.map(horizon)

    def running_cost(self, horizon: int) -> ca.Function:
        if self.compiled_running is None:
            return self.problem.mapped("running_cost", horizon)
        return self.compiled_running.map(horizon)


def compiled_stage(problem: OptimalControlProblem, jit: dict[str, Any]) -> StageFunctions:
    """The dynamics and costs of one stage as compiled functions, their derivatives compiled too.

    One stage does not depend on the horizon, so one compilation (cached on disk by its C source)
    serves every horizon, and it is small: compiling the whole unrolled NLP took minutes per horizon.
    """
    options = {**jit, "der_options": jit}  # the solver's Jacobians and Hessians, compiled alike
    x, u = ca.SX.sym("x", problem.n), ca.SX.sym("u", problem.m)
    return StageFunctions(
        problem,
        terminal_cost=ca.Function("l_T", [x], [problem.terminal_cost(x)], ["x"], ["l_T"], options),
        compiled_dynamics=ca.Function("f", [x, u], [problem.dynamics(x, u)], ["x", "u"], ["x_next"], options),
        compiled_running=ca.Function("l", [x, u], [problem.running_cost(x, u)], ["x", "u"], ["l"], options),
    )


def build_nlpsol(
    name: str,
    opts: TOSettings,
    problem: OptimalControlProblem,
    nlp_for: Callable[[StageFunctions], tuple[dict[str, Any], dict[str, Any]]],
    stage: StageFunctions | None,
) -> tuple[ca.Function, StageFunctions | None]:
    """``nlpsol`` over the NLP that ``nlp_for`` builds from interpreted or (``to.codegen``)
    compiled stage functions; returns it with the compiled stage functions to reuse (``stage``:
    those of an earlier build, whose derivatives CasADi keeps, so a new horizon compiles little)."""
    interpreted = StageFunctions(problem, problem.terminal_cost)
    if stage is None:
        compiler = codegen.find_compiler() if opts.codegen != "false" else None
        if opts.codegen == "true" and compiler is None:
            _warn_once("to.codegen: true, but no C compiler (cc, gcc or $CC) was found; TO runs interpreted")
        if compiler is None:
            return ca.nlpsol(name, opts.solver, *nlp_for(interpreted)), None
        stage = compiled_stage(problem, codegen.jit_options(codegen.codegen_dir(opts.cache_dir), compiler))
    try:
        # CasADi writes the C source of a derivative into the current directory when the solver
        # derives it, which may happen in any build.
        with codegen.in_scratch_directory():
            return ca.nlpsol(name, opts.solver, *nlp_for(stage)), stage
    except (OSError, RuntimeError) as exc:
        first = " ".join(str(exc).split())[:200]
        _warn_once(f"to.codegen: compiling the NLP functions failed ({first}); TO runs interpreted")
        return ca.nlpsol(name, opts.solver, *nlp_for(interpreted)), None
