"""A study's numbers: per run (final policy mean, points improved and worse, wall time, TO failures),
per variant (median and quartiles over seeds, P3 and its ratio to the reference variant), and the
table written as Markdown and JSON.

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


def episodes_to_reach(curve: Mapping[int, float], fraction: float = P3_FRACTION) -> int | None:
    """TO episodes at which ``curve`` (episodes → mean cost, naive at 0) first comes within ``fraction``
    of its naive → final gap; None when the final value is not below the naive one (beyond round-off)."""
    points = sorted(curve.items())
    if len(points) < 2 or points[0][0] != 0:
        return None
    naive, final = points[0][1], points[-1][1]
    gap = naive - final
    # A gap within round-off of the naive value is no gain (as for a point, see IMPROVEMENT_RTOL).
    if not (math.isfinite(gap) and gap > IMPROVEMENT_RTOL * max(1.0, abs(naive))):
        return None
    threshold = final + fraction * gap
    return next(episodes for episodes, value in points if value <= threshold)


@dataclass
class RunSummary:
    """One finished run's numbers."""

    variant: str
    seed: int
    run_dir: str
    updates: int
    to_episodes: int
    final_mean: float | None
    naive_mean: float | None
    points: int
    improved: int | None
    worse: int | None
    same: int | None
    policy_failures: int | None
    to_failures: int
    to_fallbacks: int
    to_timeouts: int
    wall_seconds: float
    critic_value_loss: float | None
    critic_gradient_loss: float | None
    p3_episodes: int | None
    curve: dict[int, float]

    def row(self) -> dict[str, Any]:
        """JSON row (the curve with string keys)."""
        out = asdict(self)
        out["curve"] = {str(k): v for k, v in self.curve.items()}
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
    curve = curve_by_episodes(points)
    return RunSummary(
        variant=variant,
        seed=seed,
        run_dir=str(run_dir),
        updates=final.updates,
        to_episodes=final.to_episodes,
        final_mean=_finite(final.summary.get("mean")),
        naive_mean=_finite(naive.summary.get("mean")),
        points=int(final.summary.get("points", 0)),
        improved=gain.get("improved"),
        worse=gain.get("worse"),
        same=gain.get("same"),
        policy_failures=gain.get("policy_failures"),
        to_failures=int(last.get("to_failures", 0)),
        to_fallbacks=int(sum(int(r.get("to_fallbacks") or 0) for r in iterations)),
        to_timeouts=int(sum(int(r.get("to_timeouts") or 0) for r in iterations)),
        wall_seconds=wall,
        critic_value_loss=_finite(last.get("critic_value_loss")),
        critic_gradient_loss=_finite(last.get("critic_gradient_loss")),
        p3_episodes=episodes_to_reach(curve),
        curve=curve,
    )


def _quartiles(values: Sequence[float | int | None]) -> dict[str, float | None]:
    finite = np.array([float(v) for v in values if v is not None and math.isfinite(float(v))])
    if not finite.size:
        return {"median": None, "q1": None, "q3": None}
    q1, median, q3 = np.percentile(finite, [25, 50, 75])
    return {"median": float(median), "q1": float(q1), "q3": float(q3)}


def summarize_variant(
    name: str, runs: Sequence[RunSummary], planned: int, rows: Sequence[Mapping[str, Any]]
) -> dict[str, Any]:
    """Median and quartiles over the variant's finished runs, and P3 of its median curve (``rows``:
    the aggregated compare rows of this variant)."""
    median_curve = {int(r["to_episodes"]): float(r["median"]) for r in rows}
    return {
        "variant": name,
        "runs": len(runs),
        "planned_runs": planned,
        "seeds": [r.seed for r in runs],
        "final_mean": _quartiles([r.final_mean for r in runs]),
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
        "p3_episodes": episodes_to_reach(median_curve) if median_curve else None,
        "p3_ratio": None,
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


MARKDOWN_COLUMNS = (
    "variant",
    "runs",
    "final mean, median [q1, q3]",
    "naive mean",
    "improved",
    "worse",
    "P3 (TO episodes)",
    "P3 ratio",
    "wall s / run",
    "TO failures",
    "fallbacks",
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
                _spread(v["final_mean"]),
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


def markdown(record: Mapping[str, Any]) -> str:
    """summary.md: the variant table with what its columns mean."""
    head = f"# Study {record['study']}\n\n"
    if record.get("description"):
        head += f"{record['description']}\n\n"
    head += (
        f"Region `{record['region']}`; medians over the finished seeds of each variant, quartiles in "
        "brackets. improved / worse: points of the final policy's grid against the naive warm start "
        f"(median over seeds). P3: TO episodes at which the median learning curve first comes within "
        f"{P3_FRACTION:.0%} of its naive → final gap; ratio: against `{record['reference']}`. Wall time: "
        "TO and update phases of training per run. TO failures and fallbacks: totals over the runs.\n\n"
    )
    lines = ["| " + " | ".join(MARKDOWN_COLUMNS) + " |", "|" + " --- |" * len(MARKDOWN_COLUMNS)]
    lines += ["| " + " | ".join(cells) + " |" for cells in markdown_rows(record["variants"])]
    return head + "\n".join(lines) + "\n"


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
