"""A study's numbers: per run (final policy mean with fallback and over the solved points, failures,
points improved and worse, wall time, TO failures), per variant (median and quartiles over seeds, P3
and its ratio to the reference variant, the TO episodes to first reach given levels), and the tables
written as Markdown and JSON.

The headline mean is the one *with fallback*: the policy warm start's cost where it solved, the naive
one where it failed (what training's fallback, and a user, gets). The median curves are of that mean.
P3 is the number of TO episodes a variant's median learning curve needs to first come within 10 %
of its naive → final gap: the first count e with median(e) ≤ final + 0.1 · (naive − final).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cacto_cli.evaluation.comparison import IMPROVEMENT_RTOL
from cacto_cli.evaluation.curves import CurvePoint, curve_by_episodes

P3_FRACTION = 0.1


def first_reach(curve: Mapping[int, float | None], level: float) -> int | None:
    """The first TO-episode count at which ``curve`` is at or below ``level`` (None: never)."""
    return next((e for e, v in sorted(curve.items()) if v is not None and v <= level), None)


def episodes_to_reach(curve: Mapping[int, float | None], fraction: float = P3_FRACTION) -> int | None:
    """TO episodes at which ``curve`` (episodes → mean cost, naive at 0) first comes within ``fraction``
    of its naive → final gap; None when the final value is not below the naive one (beyond round-off)."""
    points = sorted((e, v) for e, v in curve.items() if v is not None)
    if len(points) < 2 or points[0][0] != 0:
        return None
    naive, final = points[0][1], points[-1][1]
    gap = naive - final
    # A gap within round-off of the naive value is no gain (as for a point, see IMPROVEMENT_RTOL).
    if not (math.isfinite(gap) and gap > IMPROVEMENT_RTOL * max(1.0, abs(naive))):
        return None
    return first_reach(curve, final + fraction * gap)


# The automatic levels: these fractions of the reference variant's naive → final gap (1: its final value).
AUTO_LEVEL_FRACTIONS = (0.5, 0.9, 1.0)


def automatic_levels(naive: float | None, final: float | None) -> tuple[float, ...]:
    """Levels at :data:`AUTO_LEVEL_FRACTIONS` of the way from ``naive`` to ``final`` (the reference
    variant's medians); none when the final is not below the naive mean."""
    if naive is None or final is None or not final < naive:
        return ()
    return tuple(final + (1.0 - f) * (naive - final) for f in AUTO_LEVEL_FRACTIONS)


def level_table(
    curves: Mapping[str, Mapping[int, float | None]], levels: Sequence[float], reference: str
) -> list[dict[str, Any]]:
    """Per level: the episodes each variant's median curve needs to first reach it, and the ratio of
    each to the reference variant's (None where either never reaches it)."""
    rows = []
    for level in levels:
        episodes = {name: first_reach(curve, level) for name, curve in curves.items()}
        base = episodes.get(reference)
        ratios = {name: e / base if e is not None and base else None for name, e in episodes.items()}
        rows.append({"level": float(level), "episodes": episodes, "ratio": ratios})
    return rows


@dataclass
class RunSummary:
    """One finished run's numbers."""

    variant: str
    seed: int
    run_dir: str
    updates: int
    to_episodes: int
    final_fallback_mean: float | None  # the naive cost where the policy's warm start failed
    final_mean: float | None  # over the points the policy's warm start solved
    naive_mean: float | None
    points: int
    improved: int | None
    worse: int | None
    same: int | None
    policy_failures: int | None
    unsolved: int | None  # final grid points where both warm starts failed (left out of every mean)
    to_failures: int
    to_fallbacks: int
    to_timeouts: int
    wall_seconds: float
    critic_value_loss: float | None
    critic_gradient_loss: float | None
    p3_episodes: int | None  # on the curve with fallback
    curve: dict[int, float | None]  # TO episodes -> mean over the solved points
    fallback_curve: dict[int, float | None]  # TO episodes -> mean with fallback
    failures_curve: dict[int, float | None]  # TO episodes -> policy failures

    def row(self) -> dict[str, Any]:
        """JSON row (the curves with string keys)."""
        out = asdict(self)
        for key in ("curve", "fallback_curve", "failures_curve"):
            out[key] = {str(k): v for k, v in getattr(self, key).items()}
        return out


def _finite(value: Any) -> float | None:
    try:
        number = float(value)
    except (TypeError, ValueError):
        return None
    return number if math.isfinite(number) else None


def summarize_run(
    variant: str, seed: int, run_dir: Path, points: Sequence[CurvePoint], metrics: Sequence[Mapping[str, Any]]
) -> RunSummary:
    """A run's numbers from its learning curve (naive first, final checkpoint last) and metrics.jsonl."""
    naive, final = points[0], points[-1]
    gain = final.improvement or {}
    iterations = [r for r in metrics if r.get("type") == "iteration"]
    wall = sum(
        float(r.get(key) or 0.0)
        for r in iterations
        for key in ("seconds_rollout", "seconds_to", "seconds_updates")
    )
    last = iterations[-1] if iterations else {}
    fallback_curve = curve_by_episodes(points, "fallback_mean")
    return RunSummary(
        variant=variant,
        seed=seed,
        run_dir=str(run_dir),
        updates=final.updates,
        to_episodes=final.to_episodes,
        final_fallback_mean=_finite((final.fallback or {}).get("mean")),
        final_mean=_finite(final.summary.get("mean")),
        naive_mean=_finite(naive.summary.get("mean")),
        points=int(final.summary.get("points", 0)),
        improved=gain.get("improved"),
        worse=gain.get("worse"),
        same=gain.get("same"),
        policy_failures=gain.get("policy_failures"),
        unsolved=(final.fallback or {}).get("unsolved"),
        to_failures=int(last.get("to_failures", 0)),
        to_fallbacks=int(sum(int(r.get("to_fallbacks") or 0) for r in iterations)),
        to_timeouts=int(sum(int(r.get("to_timeouts") or 0) for r in iterations)),
        wall_seconds=wall,
        critic_value_loss=_finite(last.get("critic_value_loss")),
        critic_gradient_loss=_finite(last.get("critic_gradient_loss")),
        p3_episodes=episodes_to_reach(fallback_curve),
        curve=curve_by_episodes(points, "mean"),
        fallback_curve=fallback_curve,
        failures_curve=curve_by_episodes(points, "failures"),
    )


def _quartiles(values: Sequence[float | int | None]) -> dict[str, float | None]:
    finite = np.array([float(v) for v in values if v is not None and math.isfinite(float(v))])
    if not finite.size:
        return {"median": None, "q1": None, "q3": None}
    q1, median, q3 = np.percentile(finite, [25, 50, 75])
    return {"median": float(median), "q1": float(q1), "q3": float(q3)}


def _range(values: Sequence[float | int | None]) -> dict[str, float | None]:
    stats = _quartiles(values)
    finite = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    return {"median": stats["median"], "min": min(finite, default=None), "max": max(finite, default=None)}


def median_curve(rows: Sequence[Mapping[str, Any]], key: str = "fallback_median") -> dict[int, float | None]:
    """TO episodes -> ``key`` of a variant's aggregated compare rows (the median curve with fallback)."""
    return {int(r["to_episodes"]): r.get(key) for r in rows}


def summarize_variant(
    name: str, runs: Sequence[RunSummary], planned: int, rows: Sequence[Mapping[str, Any]]
) -> dict[str, Any]:
    """Median and quartiles over the variant's finished runs, and P3 of its median curve with fallback
    (``rows``: the aggregated compare rows of this variant, see curves.compare_rows)."""
    curve = median_curve(rows)
    return {
        "variant": name,
        "runs": len(runs),
        "planned_runs": planned,
        "seeds": [r.seed for r in runs],
        "final_fallback_mean": _quartiles([r.final_fallback_mean for r in runs]),
        "final_mean": _quartiles([r.final_mean for r in runs]),
        "policy_failures": _range([r.policy_failures for r in runs]),
        "naive_mean": _quartiles([r.naive_mean for r in runs])["median"],
        "points": max((r.points for r in runs), default=0),
        "improved": _quartiles([r.improved for r in runs]),
        "worse": _quartiles([r.worse for r in runs]),
        "wall_seconds": _quartiles([r.wall_seconds for r in runs]),
        "to_episodes": _quartiles([r.to_episodes for r in runs])["median"],
        "to_failures": sum(r.to_failures for r in runs),
        "to_fallbacks": sum(r.to_fallbacks for r in runs),
        "critic_value_loss": _quartiles([r.critic_value_loss for r in runs])["median"],
        "critic_gradient_loss": _quartiles([r.critic_gradient_loss for r in runs])["median"],
        "p3_episodes": episodes_to_reach(curve) if curve else None,
        "p3_ratio": None,
        "median_curve": {str(e): v for e, v in sorted(curve.items())},
    }


def add_p3_ratios(variants: Sequence[dict[str, Any]], reference: str) -> None:
    """Each variant's P3 divided by the reference variant's (None where either is missing)."""
    base = next((v["p3_episodes"] for v in variants if v["variant"] == reference), None)
    for variant in variants:
        p3 = variant["p3_episodes"]
        variant["p3_ratio"] = p3 / base if p3 is not None and base else None


def _cell(value: Any, digits: int = 4) -> str:
    if value is None:
        return "–"
    if isinstance(value, float):
        return f"{value:.{digits}g}"
    return str(value)


def _spread(stats: Mapping[str, Any]) -> str:
    if stats["median"] is None:
        return "–"
    return f"{_cell(stats['median'])} [{_cell(stats['q1'])}, {_cell(stats['q3'])}]"


def _range_cell(stats: Mapping[str, Any]) -> str:
    if stats["median"] is None:
        return "–"
    return f"{_cell(stats['median'], 3)} ({_cell(stats['min'], 3)}–{_cell(stats['max'], 3)})"


MARKDOWN_COLUMNS = (
    "variant",
    "runs",
    "final mean with fallback, median [q1, q3]",
    "solved-only mean, median [q1, q3]",
    "policy failures, median (range)",
    "naive mean",
    "improved",
    "worse",
    "P3 (TO episodes)",
    "P3 ratio",
    "wall s / run",
    "training TO failures",
    "training fallbacks",
    "V loss",
    "V_x loss",
)


def markdown_rows(variants: Sequence[Mapping[str, Any]]) -> list[list[str]]:
    """The cells of the summary table, one row per variant (also what the CLI prints)."""
    rows = []
    for v in variants:
        rows.append(
            [
                v["variant"],
                f"{v['runs']}/{v['planned_runs']}",
                _spread(v["final_fallback_mean"]),
                _spread(v["final_mean"]),
                _range_cell(v["policy_failures"]),
                _cell(v["naive_mean"]),
                f"{_cell(v['improved']['median'], 3)} / {v['points']}",
                _cell(v["worse"]["median"], 3),
                _cell(v["p3_episodes"]),
                _cell(v["p3_ratio"], 3),
                _cell(v["wall_seconds"]["median"], 3),
                str(v["to_failures"]),
                str(v["to_fallbacks"]),
                _cell(v["critic_value_loss"], 3),
                _cell(v["critic_gradient_loss"], 3),
            ]
        )
    return rows


RUN_COLUMNS = (
    "variant",
    "seed",
    "TO episodes",
    "final mean with fallback",
    "solved-only mean",
    "policy failures",
    "improved / worse",
)


def run_rows(runs: Sequence[Mapping[str, Any]]) -> list[list[str]]:
    """One row per finished run: its final grid against the naive warm start."""
    return [
        [
            r["variant"],
            str(r["seed"]),
            str(r["to_episodes"]),
            _cell(r["final_fallback_mean"]),
            _cell(r["final_mean"]),
            _cell(r["policy_failures"]),
            f"{_cell(r['improved'])} / {_cell(r['worse'])}",
        ]
        for r in runs
    ]


def level_columns(record: Mapping[str, Any]) -> list[str]:
    """The header of the level table: the level, each variant's episodes, each other variant's ratio."""
    names = [v["variant"] for v in record["variants"]]
    reference = record["reference"]
    return ["level", *names, *(f"{n} / {reference}" for n in names if n != reference)]


def level_rows(record: Mapping[str, Any]) -> list[list[str]]:
    """The cells of the level table (see :func:`level_table`)."""
    names = [v["variant"] for v in record["variants"]]
    reference = record["reference"]
    return [
        [
            f"≤ {_cell(row['level'])}",
            *(_cell(row["episodes"].get(n)) for n in names),
            *(_cell(row["ratio"].get(n), 3) for n in names if n != reference),
        ]
        for row in record["levels"]["rows"]
    ]


def _table(columns: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(columns) + " |", "|" + " --- |" * len(columns)]
    return "\n".join([*lines, *("| " + " | ".join(cells) + " |" for cells in rows)])


def markdown(record: Mapping[str, Any]) -> str:
    """summary.md: the variant table, the per-run table and the level table, with what they mean."""
    head = f"# Study {Path(record['study']).stem}\n\n"
    if record.get("description"):
        head += f"{record['description']}\n\n"
    head += (
        f"Study file `{record['study']}`; it and the run directories are named relative to this "
        "folder (the study directory), in summary.json too.\n\n"
    )
    head += (
        f"Region `{record['region']}`; medians over the finished seeds of each variant, quartiles in "
        "brackets. Mean with fallback: the region mean of the policy warm start's TO cost, with the "
        "naive warm start's cost at the points where the policy's failed (what training's fallback "
        "gives; a point where both failed is left out, as of every mean); solved-only: over the points "
        "the policy's solved. Policy failures: final grid points where the policy warm start failed "
        "(median and range over seeds). improved / worse: points of the final policy's grid against the "
        f"naive warm start (median over seeds). P3: TO episodes at which the median learning curve with "
        f"fallback first comes within {P3_FRACTION:.0%} of its naive → final gap; ratio: against "
        f"`{record['reference']}`. Wall time: TO and update phases of training per run. Training TO "
        "failures and fallbacks: totals over the runs.\n\n"
    )
    text = head + _table(MARKDOWN_COLUMNS, markdown_rows(record["variants"])) + "\n"
    if record.get("runs"):
        text += "\n## Runs\n\nThe final checkpoint of each finished run.\n\n"
        text += _table(RUN_COLUMNS, run_rows(record["runs"])) + "\n"
    levels = record.get("levels") or {}
    text += "\n## TO episodes for the median curve to first reach a mean of L\n\n"
    text += (
        "The median over seeds of the region mean with fallback, each run at its latest curve checkpoint "
        "at or before the count (the naive mean at 0 episodes); – where a curve never reaches the level. "
        f"Levels: {levels.get('source', '–')}.\n\n"
    )
    if levels.get("rows"):
        text += _table(level_columns(record), level_rows(record)) + "\n"
    else:
        text += "No levels.\n"
    return text


def write_atomic(path: Path, text: str) -> Path:
    """Write ``text`` to a temporary file and rename it over ``path``."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
    return path


def write_summary(out: Path, record: Mapping[str, Any]) -> dict[str, Path]:
    """``summary.json`` and ``summary.md`` in ``out`` (each replaced whole, never appended to)."""
    return {
        "summary_json": write_atomic(out / "summary.json", json.dumps(record, indent=2)),
        "summary_md": write_atomic(out / "summary.md", markdown(record)),
    }
