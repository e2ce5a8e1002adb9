"""A study file: the base configuration, its variants (``--set`` lists), the seeds, the output
directory and the evaluation; read with safe_load and checked completely before anything runs.

Every problem is one :class:`~cacto_cli.errors.UserInputError` naming the study file and the key,
e.g. ``di.yaml: variants.CACTO.set: training.k_S: unknown key (did you mean 'k_s'?)``.
"""

from __future__ import annotations

import copy
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cacto_cli.config import (
    LoadedConfig,
    apply_overrides,
    build_problem_parts,
    parse_override,
    read_yaml,
    resolve_settings,
)
from cacto_cli.errors import InvalidArgument, UserInputError
from cacto_cli.plugins import suggest
from cacto_cli.settings import Settings

TOP_KEYS = ("description", "base", "out", "seeds", "set", "reference", "levels", "variants", "evaluation")
VARIANT_KEYS = ("name", "description", "set", "checkpoints")
EVALUATION_KEYS = ("region", "mesh", "fix", "warm_start", "checkpoints")
CHECKPOINT_RULES = ("every", "every_episodes")
STUDY_WARM_STARTS = ("both", "policy")
# Characters a variant name may hold: it names a folder of the study directory.
NAME_CHARACTERS = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_.=+-")


@dataclass(frozen=True)
class CheckpointChoice:
    """Which checkpoints the learning curves use.

    ``all``: every checkpoint; ``every`` N: the first checkpoint at or after each multiple of N
    updates; ``every_episodes`` N: the first iteration-end checkpoint at or after each multiple of N
    TO episodes; ``updates`` [a, b, ...]: the first checkpoint at or after each. The final
    checkpoint is always included.
    """

    rule: str = "all"
    value: int | tuple[int, ...] | None = None

    def describe(self) -> str:
        """The choice as it would be written in a study file."""
        if self.rule == "all":
            return "all"
        if self.rule == "updates":
            return "[" + ", ".join(str(v) for v in self.value or ()) + "]"  # type: ignore[union-attr]
        return f"{{{self.rule}: {self.value}}}"


@dataclass(frozen=True)
class StudyEvaluation:
    """The evaluation of every finished run: a region grid on the final checkpoint and the curves."""

    region: str = "hard"
    mesh: float | None = None
    fix: Mapping[str, float] = field(default_factory=dict)
    warm_start: str = "both"
    checkpoints: CheckpointChoice = field(default_factory=CheckpointChoice)


@dataclass(frozen=True)
class Variant:
    """One variant: a name and the overrides applied to the base configuration (after the common ones)."""

    name: str
    overrides: tuple[str, ...]
    data: Mapping[str, Any]  # the raw configuration: base, common and own overrides applied
    description: str = ""
    checkpoints: CheckpointChoice | None = None  # the learning curve's, where it differs from the study's

    @property
    def folder(self) -> str:
        """The variant's folder in the study directory."""
        return self.name

    def settings_for(self, seed: int, source: str) -> Settings:
        """The resolved settings of this variant's run with ``seed``."""
        data = copy.deepcopy(dict(self.data))
        training = data.setdefault("training", {})
        training["seed"] = seed
        return resolve_settings(data, source)


@dataclass(frozen=True)
class StudySpec:
    """A checked study file."""

    path: Path
    description: str
    base: Path
    out: Path
    seeds: tuple[int, ...]
    common: tuple[str, ...]
    variants: tuple[Variant, ...]
    reference: str
    evaluation: StudyEvaluation
    # Region means for the "TO episodes to first reach L" table; None: chosen from the reference
    # variant's results (see cacto_cli.study.summary.automatic_levels).
    levels: tuple[float, ...] | None = None

    def variant(self, name: str) -> Variant:
        """The variant called ``name``."""
        for variant in self.variants:
            if variant.name == name:
                return variant
        names = [v.name for v in self.variants]
        raise InvalidArgument(
            "only", f"unknown variant {name!r}{suggest(name, names)}; variants: {', '.join(names)}"
        )

    def checkpoints_of(self, variant: Variant) -> CheckpointChoice:
        """The checkpoints of the variant's learning curves."""
        return variant.checkpoints or self.evaluation.checkpoints

    def run_path(self, variant: Variant, seed: int) -> Path:
        """``<out>/<variant>/s<seed>``."""
        return self.out / variant.folder / f"s{seed}"

    def record(self, relative_to: Path | None = None) -> dict[str, Any]:
        """The study as plain data (written next to the runs as study.json); ``relative_to``: its
        paths relative to that folder (see :func:`portable_path`), else as given."""
        evaluation = self.evaluation
        where = str if relative_to is None else lambda path: portable_path(path, relative_to)
        return {
            "study": where(self.path),
            "description": self.description,
            "base": where(self.base),
            "out": where(self.out),
            "seeds": list(self.seeds),
            "set": list(self.common),
            "reference": self.reference,
            "levels": "auto" if self.levels is None else list(self.levels),
            "variants": [
                {"name": v.name, "description": v.description, "set": list(v.overrides)}
                for v in self.variants
            ],
            "evaluation": {
                "region": evaluation.region,
                "mesh": evaluation.mesh,
                "fix": dict(evaluation.fix),
                "warm_start": evaluation.warm_start,
                "checkpoints": evaluation.checkpoints.describe(),
            },
        }


def portable_path(path: str | os.PathLike[str], folder: str | os.PathLike[str]) -> str:
    """``path`` relative to ``folder`` (``..`` where needed; both taken from the current directory
    when relative), so that files written into ``folder`` name no machine's absolute paths and
    resolve wherever ``folder`` is moved with what it refers to; a path on another drive stays
    absolute."""
    try:
        return Path(os.path.relpath(os.path.abspath(path), os.path.abspath(folder))).as_posix()
    except ValueError:  # Windows: no relative path between two drives
        return str(Path(path).absolute())


class _Checker:
    """Raises one-line errors naming the study file and the key."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def fail(self, key: str, message: str) -> UserInputError:
        return UserInputError(f"{self.path}: {key}: {message}")

    def keys(self, where: str, mapping: Mapping[str, Any], allowed: Sequence[str]) -> None:
        for key in mapping:
            if key not in allowed:
                name = f"{where}.{key}" if where else str(key)
                raise self.fail(name, f"unknown key{suggest(str(key), allowed)} (keys: {', '.join(allowed)})")

    def positive_int(self, key: str, value: Any) -> int:
        if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
            raise self.fail(key, f"expected a positive integer, got {value!r}")
        return value

    def text(self, key: str, value: Any) -> str:
        if not isinstance(value, str) or not value.strip():
            raise self.fail(key, f"expected a non-empty string, got {value!r}")
        return value

    def overrides(self, key: str, value: Any) -> tuple[str, ...]:
        if value is None:
            return ()
        if not isinstance(value, list):
            raise self.fail(key, f"expected a list of KEY=VALUE strings, got {value!r}")
        out = []
        for k, item in enumerate(value):
            if not isinstance(item, str) or "=" not in item or not item.split("=", 1)[0].strip():
                raise self.fail(f"{key}[{k}]", f"expected KEY=VALUE (e.g. training.k_s=0), got {item!r}")
            parts, _value = parse_override(item)
            if not all(part.strip() for part in parts):
                raise self.fail(f"{key}[{k}]", f"empty key in {item!r}")
            if parts == ["training", "seed"]:
                raise self.fail(f"{key}[{k}]", "training.seed is set by the study's seeds")
            out.append(item)
        return tuple(out)


def _seeds(check: _Checker, value: Any) -> tuple[int, ...]:
    if isinstance(value, int) and not isinstance(value, bool):
        return tuple(range(check.positive_int("seeds", value)))
    if not isinstance(value, list) or not value:
        raise check.fail("seeds", f"expected a count or a non-empty list of seeds, got {value!r}")
    for seed in value:
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise check.fail("seeds", f"expected integers >= 0, got {seed!r}")
    if len(set(value)) != len(value):
        raise check.fail("seeds", f"a seed is listed twice: {value}")
    return tuple(value)


def _checkpoints(check: _Checker, value: Any, key: str = "evaluation.checkpoints") -> CheckpointChoice:
    if value is None or value == "all":
        return CheckpointChoice()
    if isinstance(value, list):
        if not value:
            raise check.fail(
                key, "expected 'all', {every: N}, {every_episodes: N} or a list of update counts"
            )
        counts = tuple(check.positive_int(key, v) for v in value)
        return CheckpointChoice("updates", tuple(sorted(set(counts))))
    if isinstance(value, dict) and len(value) == 1:
        (rule, count), *_ = value.items()
        if rule not in CHECKPOINT_RULES:
            raise check.fail(
                f"{key}.{rule}",
                f"unknown rule{suggest(str(rule), CHECKPOINT_RULES)} (rules: every, every_episodes)",
            )
        return CheckpointChoice(str(rule), check.positive_int(f"{key}.{rule}", count))
    raise check.fail(
        key, f"expected 'all', {{every: N}}, {{every_episodes: N}} or a list of update counts, got {value!r}"
    )


def _number(check: _Checker, key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise check.fail(key, f"expected a finite number, got {value!r}")
    return float(value)


def _evaluation(check: _Checker, value: Any) -> StudyEvaluation:
    if value is None:
        return StudyEvaluation()
    if not isinstance(value, dict):
        raise check.fail("evaluation", f"expected a mapping, got {value!r}")
    check.keys("evaluation", value, EVALUATION_KEYS)
    region = check.text("evaluation.region", value.get("region", "hard"))
    mesh = value.get("mesh")
    if mesh is not None:
        mesh = _number(check, "evaluation.mesh", mesh)
        if mesh <= 0:
            raise check.fail("evaluation.mesh", f"must be > 0, got {mesh:g}")
    fix_raw = value.get("fix") or {}
    if not isinstance(fix_raw, dict):
        raise check.fail("evaluation.fix", f"expected a mapping of state names to numbers, got {fix_raw!r}")
    fix = {str(k): _number(check, f"evaluation.fix.{k}", v) for k, v in fix_raw.items()}
    warm_start = value.get("warm_start", "both")
    if warm_start not in STUDY_WARM_STARTS:
        raise check.fail("evaluation.warm_start", f"must be both or policy, got {warm_start!r}")
    return StudyEvaluation(region, mesh, fix, warm_start, _checkpoints(check, value.get("checkpoints")))


def _levels(check: _Checker, value: Any) -> tuple[float, ...] | None:
    if value is None or value == "auto":
        return None
    if not isinstance(value, list):
        raise check.fail(
            "levels", f"expected 'auto' or a list of region mean costs (e.g. [75, 60]), got {value!r}"
        )
    levels = tuple(_number(check, f"levels[{k}]", v) for k, v in enumerate(value))
    if len(set(levels)) != len(levels):
        raise check.fail("levels", f"a level is listed twice: {value}")
    return levels


def _resolve_base(check: _Checker, value: Any) -> Path:
    text = check.text("base", value)
    base = Path(os.path.expanduser(text))
    if not base.is_absolute():
        base = check.path.parent / base
    if not base.is_file():
        raise check.fail("base", f"{text}: no such configuration file (paths are relative to the study file)")
    return base


def _build(check: _Checker, key: str, data: Mapping[str, Any], seed: int) -> LoadedConfig:
    """Resolve and build a configuration; its errors are named under ``key`` of the study file."""
    trial = copy.deepcopy(dict(data))
    training = trial.setdefault("training", {})
    if not isinstance(training, dict):
        raise check.fail(key, "training: expected a mapping")
    training["seed"] = seed
    source = f"{check.path}: {key}"
    return build_problem_parts(resolve_settings(trial, source), source)


def _apply(check: _Checker, key: str, data: dict[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    try:
        return apply_overrides(data, list(overrides))
    except UserInputError as exc:
        raise check.fail(key, str(exc).removeprefix("--set ")) from None


def _check_grid(check: _Checker, evaluation: StudyEvaluation, loaded: LoadedConfig, key: str) -> None:
    from cacto_cli.evaluation.grid import GridSpec

    names = tuple(loaded.system.state_names)
    for name in evaluation.fix:
        if name not in names:
            raise check.fail(
                f"evaluation.fix.{name}", f"unknown state of {key}; states are {', '.join(names)}"
            )
    try:
        GridSpec(evaluation.region, evaluation.mesh, dict(evaluation.fix)).check(loaded)
    except InvalidArgument as exc:
        raise check.fail(f"evaluation.{exc.argument}", exc.message) from None


def load_study(path: str | os.PathLike[str], out: str | os.PathLike[str] | None = None) -> StudySpec:
    """Read and check a study file: keys, seeds, every variant's configuration (built), the region.

    ``out`` overrides the file's ``out`` (relative paths: to the current directory).
    """
    study_path = Path(path)
    if study_path.is_dir():
        raise UserInputError(f"{study_path}: is a directory; give a study file (YAML)")
    raw = read_yaml(study_path)
    check = _Checker(study_path)
    check.keys("", raw, TOP_KEYS)
    for required in ("base", "seeds", "variants"):
        if required not in raw:
            raise check.fail(required, "missing")
    description = raw.get("description") or ""
    if not isinstance(description, str):
        raise check.fail("description", f"expected a string, got {description!r}")
    base = _resolve_base(check, raw["base"])
    seeds = _seeds(check, raw["seeds"])
    common = check.overrides("set", raw.get("set"))
    evaluation = _evaluation(check, raw.get("evaluation"))
    levels = _levels(check, raw.get("levels"))
    out_dir = (
        Path(out)
        if out is not None
        else Path(check.text("out", raw.get("out", f"runs/studies/{study_path.stem}")))
    )

    base_data = read_yaml(base)
    # The base on its own first, so that an error in it is named by its own file.
    build_problem_parts(resolve_settings(base_data, str(base)), str(base))
    common_data = _apply(check, "set", base_data, common)
    if common:
        _build(check, "set", common_data, seeds[0])

    variants_raw = raw["variants"]
    if not isinstance(variants_raw, list) or not variants_raw:
        raise check.fail("variants", "expected a non-empty list of {name, set}")
    variants: list[Variant] = []
    for k, item in enumerate(variants_raw):
        where = f"variants[{k}]"
        if not isinstance(item, dict):
            raise check.fail(where, f"expected a mapping with name and set, got {item!r}")
        check.keys(where, item, VARIANT_KEYS)
        if "name" not in item:
            raise check.fail(f"{where}.name", "missing")
        name = check.text(f"{where}.name", item["name"])
        if not set(name) <= NAME_CHARACTERS or name.startswith("."):
            raise check.fail(
                f"{where}.name", f"{name!r}: use letters, digits and _ . = + - (it names a folder)"
            )
        if any(v.name == name for v in variants):
            raise check.fail(f"{where}.name", f"{name!r} is used twice")
        key = f"variants.{name}"
        overrides = check.overrides(f"{key}.set", item.get("set"))
        variant_description = item.get("description") or ""
        if not isinstance(variant_description, str):
            raise check.fail(f"{key}.description", f"expected a string, got {variant_description!r}")
        data = _apply(check, f"{key}.set", common_data, overrides)
        loaded = _build(check, f"{key}.set", data, seeds[0])
        _check_grid(check, evaluation, loaded, key)
        own = (
            _checkpoints(check, item["checkpoints"], f"{key}.checkpoints") if "checkpoints" in item else None
        )
        variants.append(Variant(name, overrides, data, variant_description, own))

    reference = raw.get("reference", variants[0].name)
    if reference not in [v.name for v in variants]:
        names = [v.name for v in variants]
        raise check.fail("reference", f"unknown variant {reference!r}{suggest(str(reference), names)}")
    return StudySpec(
        study_path, description, base, out_dir, seeds, common, tuple(variants), reference, evaluation, levels
    )
