"""A cost as a sum of named, weighted terms (crocoddyl's ``CostModelSum.addCost(name, cost, weight)``).

    total = CostSum(system)
    total.add("goal", goal_distance, weight=10.0, terminal=goal_distance_T)
    total.add_control_limit_penalty()      # the framework's Σ_j (u_j / u_max,j)^10
    cost = total.build("tip_target", geometry=(Marker(goal),))

Each term is a CasADi function of (x, u) for the running cost and/or of x for the terminal cost;
the built :class:`~cacto_cli.contracts.Cost` has running = Σ weight·running term and terminal =
Σ weight·terminal term, and keeps the terms (``Cost.terms``) so that they can be inspected and
checked one by one (``cacto_cli.testing``).

The control-limit penalty is the framework's: with ``to.control_bounds: penalty`` (the default) the
limits are not constraints of TO, so a cost must penalize leaving them, and
:func:`control_limit_penalty` is the term the built-in costs use, Σ_j (u_j / u_max,j)^10: below 1e-3
inside 50 % of the limit, 1 at the limit, 1024 at twice the limit.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import casadi as ca
import numpy as np

from cacto_cli.contracts import Cost, CostTerm, Ellipse, Marker, PluginContractError, System

CONTROL_LIMIT_POWER = 10


def control_limit_penalty(system: System, power: int = CONTROL_LIMIT_POWER) -> ca.Function:
    """Σ_j (u_j / u_max,j)^power as a running term (x, u) → 1, for the system's control limits."""
    x, u = ca.SX.sym("x", system.n), ca.SX.sym("u", system.m)
    u_max = np.asarray(system.control_max, dtype=float)
    total: Any = 0
    for j in range(system.m):
        total = total + (u[j] / float(u_max[j])) ** power
    return ca.Function("control_limit", [x, u], [total], ["x", "u"], ["l"])


class CostSum:
    """Named weighted terms of a cost for one system; :meth:`build` gives the :class:`Cost`."""

    def __init__(self, system: System) -> None:
        self.system = system
        self._terms: list[CostTerm] = []

    def add(
        self,
        name: str,
        running: ca.Function | None = None,
        weight: float = 1.0,
        terminal: ca.Function | None = None,
    ) -> CostSum:
        """Add a term (running (x, u) → 1 and/or terminal x → 1) with its weight; returns self."""
        if any(t.name == name for t in self._terms):
            raise PluginContractError(f"cost term {name!r} added twice")
        if running is None and terminal is None:
            raise PluginContractError(f"cost term {name!r} has neither a running nor a terminal function")
        self._terms.append(CostTerm(name, float(weight), running, terminal))
        return self

    def add_control_limit_penalty(self, weight: float = 1.0, name: str = "control_limit") -> CostSum:
        """Add the framework's control-limit penalty Σ (u_j / u_max,j)^10 (running only)."""
        return self.add(name, control_limit_penalty(self.system), weight)

    @property
    def terms(self) -> tuple[CostTerm, ...]:
        """The terms added so far."""
        return tuple(self._terms)

    def build(
        self,
        name: str,
        draw: Callable[[Any], None] | None = None,
        landscape: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
        geometry: tuple[Ellipse | Marker, ...] = (),
    ) -> Cost:
        """The cost Σ weight·term as CasADi functions, with the terms attached."""
        x, u = ca.SX.sym("x", self.system.n), ca.SX.sym("u", self.system.m)
        running: Any = 0
        terminal: Any = 0
        for term in self._terms:
            if term.running is not None:
                running = running + term.weight * term.running(x, u)
            if term.terminal is not None:
                terminal = terminal + term.weight * term.terminal(x)
        return Cost(
            name,
            ca.Function("l", [x, u], [running], ["x", "u"], ["l"]),
            ca.Function("l_T", [x], [terminal], ["x"], ["l_T"]),
            draw=draw,
            landscape=landscape,
            terms=self.terms,
            geometry=geometry,
        )
