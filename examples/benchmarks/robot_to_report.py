"""robot_to.py's report: one table per system and the summary of issue 25's targets.

Every figure comes from the results robot_to.py measured (a dict per method: solver, build seconds,
and per state the solve's seconds, iterations, cost, status, success and max |u_j| / u_max,j).
"""

from __future__ import annotations

import math
import statistics
from typing import Any

ROBOTS = ("manipulator_3dof", "ur5")
LIMIT_SLACK = 1e-6  # |u| ≤ (1 + slack)·u_max counts as respecting the limit (solver tolerances)
TIE = 1e-6  # costs this close (relative, the solvers' tolerance) count as equal in "ours ≤ its"


def median(values: list[float]) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return statistics.median(finite) if finite else math.nan


def respected(solve: dict[str, Any]) -> bool:
    return bool(solve["success"]) and solve["u_ratio"] <= 1 + LIMIT_SLACK


def compare(first: dict[str, Any], other: dict[str, Any], within_limits: bool = False) -> dict[str, Any]:
    """Over the states both solved (and, with ``within_limits``, both within the limits): medians
    of the solve-time ratio other/first and of the cost difference other − first, both medians of
    the costs, and on how many of those states the first's cost is not above the other's."""
    keep = respected if within_limits else (lambda solve: bool(solve["success"]))
    both = [(a, b) for a, b in zip(first["solves"], other["solves"], strict=True) if keep(a) and keep(b)]
    return {
        "time_ratio": median([b["seconds"] / a["seconds"] for a, b in both]),
        "cost_diff": median([b["cost"] - a["cost"] for a, b in both]),
        "first_cost": median([a["cost"] for a, _ in both]),
        "other_cost": median([b["cost"] for _, b in both]),
        "first_lower": sum(a["cost"] <= b["cost"] + TIE * max(abs(b["cost"]), 1.0) for a, b in both),
        "both": len(both),
    }


def print_system(name: str, config: str, methods: dict[str, dict[str, Any]], seed: int) -> None:
    """The per-state table, the per-method summary and the ratios against the first method."""
    first_label = next(iter(methods))
    shape = methods[first_label]
    count = len(methods[first_label]["solves"])
    width = max(12, *(len(label) for label in methods))
    limits = ", ".join(f"{v:g}" for v in shape["u_max"])
    print(
        f"\n== {name} ({config}): H = {shape['horizon']}, dt = {shape['dt']:g},"
        f" u_max = [{limits}], {count} states from default_rng({seed}).uniform over the sampling box"
    )
    print(
        f"{'method':{width}s}  {'solver':8s} {'state':>5s} {'solve_s':>8s} {'iters':>5s} {'cost':>16s}"
        f"  {'status':30s} {'max|u|/u_max':>12s}"
    )
    for label, found in methods.items():
        for k, solve in enumerate(found["solves"]):
            print(
                f"{label:{width}s}  {found['solver']:8s} {k:5d} {solve['seconds']:8.3f}"
                f" {solve['iterations']:5d}"
                f" {solve['cost']:16.9e}  {solve['status']:30s} {solve['u_ratio']:12.3f}"
            )
    print(
        f"{'method':{width}s}  {'build_s':>8s} {'solved':>7s} {'limits_ok':>9s} {'median_solve_s':>14s}"
        f" {'median_iters':>12s} {'median_cost':>14s}"
    )
    for label, found in methods.items():
        solves = found["solves"]
        solved = sum(s["success"] for s in solves)
        ok = sum(respected(s) for s in solves)
        build = "-" if math.isnan(found["build"]) else f"{found['build']:.2f}"
        print(
            f"{label:{width}s}  {build:>8s} {solved:4d}/{len(solves):<2d} {ok:6d}/{len(solves):<2d}"
            f" {median([s['seconds'] for s in solves]):14.3f}"
            f" {median([s['iterations'] for s in solves]):12.1f}"
            f" {median([s['cost'] for s in solves if s['success']]):14.6e}"
        )
    if len(methods) > 1:
        print(
            f"against {first_label} (ratio other/first and cost other − first:"
            " medians over the states both solved)"
        )
        print(
            f"{'method':{width}s}  {'solve_ratio':>11s} {'cost_diff':>12s} {'first_not_higher':>16s}"
            f" {'failures':>8s}"
        )
        for label, found in list(methods.items())[1:]:
            c = compare(methods[first_label], found)
            failures = sum(not s["success"] for s in found["solves"])
            print(
                f"{label:{width}s}  {c['time_ratio']:11.3f} {c['cost_diff']:12.4e}"
                f" {c['first_lower']:>10d} of {c['both']:<3d} {failures:8d}"
            )
    croc = methods.get("BoxFDDP")
    if croc is not None:
        versions = ", ".join(f"{k} {v}" for k, v in croc["versions"].items())
        print(
            f"BoxFDDP check ({versions}): its reported cost against the engine's cost function on its"
            f" trajectory, max relative difference {croc['cost_check']:.1e}; its states against the engine's"
            f" dynamics on its controls, max |dx| {croc['dynamics_check']:.1e}"
        )
        share = median([s.get("model_seconds", math.nan) / s["seconds"] for s in croc["solves"]])
        if math.isfinite(share):
            print(
                f"BoxFDDP's time in its Python action model (pinocchio and CasADi calls, calc and calcDiff):"
                f" median {100 * share:.0f} % of a solve; the rest (its C++ solver alone) median"
                f" {median([s['seconds'] - s['model_seconds'] for s in croc['solves']]):.3f} s per solve"
            )


IPOPT_TWIN = "ipopt (same NLP)"


def engine_line(name: str, label: str, found: dict[str, Any]) -> None:
    """Solved, solved within the limits, the largest |u|/u_max and the slowest solve."""
    solves = found["solves"]
    solved = sum(s["success"] for s in solves)
    ok = sum(respected(s) for s in solves)
    worst = max((s["u_ratio"] for s in solves if s["success"]), default=math.nan)
    slowest = max(s["seconds"] for s in solves)
    print(
        f"{name} [{label}, {found['solver']}]: solved {solved}/{len(solves)}, solved within the"
        f" limits {ok}/{len(solves)} (max |u|/u_max of the solved {worst:.3g}), slowest solve {slowest:.2f} s"
        f" (to.max_seconds {found['max_seconds']:g})"
    )


def against_line(ours: dict[str, Any], label: str, other: dict[str, Any]) -> None:
    """Medians of cost and solve time against IPOPT (states both solved) or BoxFDDP (both solved
    within the limits, what the target compares)."""
    croc = label == "BoxFDDP"
    c = compare(ours, other, within_limits=croc)
    rel = (c["first_cost"] - c["other_cost"]) / max(abs(c["other_cost"]), 1e-12)
    where = "both solved within the limits" if croc else "both solved"
    target = "median cost ≤ its, faster per solve" if croc else "median cost within 1 % of its or lower"
    print(
        f"  vs {label} ({c['both']} states {where}): median cost {c['first_cost']:.6g} vs"
        f" {c['other_cost']:.6g}{'' if croc else f' ({100 * rel:+.3f} % of |its|)'}, ours ≤ its on"
        f" {c['first_lower']}/{c['both']}, median solve-time ratio ours/its"
        f" {1 / c['time_ratio']:.3f}  [target: {target}]"
    )


def print_targets(results: dict[str, dict[str, dict[str, Any]]]) -> None:
    """Issue 25's targets, as far as these runs measure them, for every engine variant: the first
    against IPOPT on the same NLP, each against BoxFDDP."""
    print("\n== targets (issue 25): each engine variant; IPOPT is the first variant's twin")
    engines: list[str] = []
    for name, methods in results.items():
        labels = list(methods)
        for label in labels:
            if label in ("BoxFDDP", IPOPT_TWIN):
                continue
            if label not in engines:
                engines.append(label)
            engine_line(name, label, methods[label])
            if label == labels[0] and IPOPT_TWIN in methods:
                against_line(methods[label], IPOPT_TWIN, methods[IPOPT_TWIN])
            if "BoxFDDP" in methods:
                against_line(methods[label], "BoxFDDP", methods["BoxFDDP"])
    robots = [r for r in ROBOTS if r in results]
    for label in engines if robots else []:
        solves = [s for r in robots for s in results[r].get(label, {"solves": []})["solves"]]
        solved = sum(s["success"] for s in solves)
        ok = sum(respected(s) for s in solves)
        print(
            f"robust (robots together, {label}): {solved}/{len(solves)} solved"
            f" ({100 * solved / max(len(solves), 1):.0f} %, target ≥ 99 %),"
            f" {ok}/{len(solves)} solved with |u| ≤ u_max at every node"
        )
