"""Grid specs: a YAML file naming a base config, grid axes, an evaluation protocol and a budget.

A spec expands (cartesian product, axis order algorithm x scenario x noise x seed) into
validated `RunConfig`s; each one's canonical-JSON hash is its run identity. Every problem is
reported as one `GridSpecError` naming the file, the dotted key, the value given and what
is allowed, before anything touches a database.

Example (see experiments/ and docs/platform.md):

    name: smoke
    base:
      train: {num_envs: 16, hidden_sizes: [32, 32]}
      env: {episode_actions: 50}
    grid:
      algorithm: [mappo, tasrp]
      scenario: [mixed]
      noise: [clean]
      seed: [0]
    eval: {rounds: 2, instances: 8}
    budget: {total_env_steps: 1152}
"""

from __future__ import annotations

import itertools
import math
import re
import reprlib
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from tasrp.config import (
    ALGORITHM_NAMES,
    ConfigError,
    RunConfig,
    make_run_config,
)
from tasrp.env.params import NOISE_MODES, SCENARIOS

AlgorithmName = Literal[ALGORITHM_NAMES]  # type: ignore[valid-type]
ScenarioName = Literal[SCENARIOS]  # type: ignore[valid-type]
NoiseName = Literal[NOISE_MODES]  # type: ignore[valid-type]
AXES = ("algorithm", "scenario", "noise", "seed")
_VALUE_REPR_LIMIT = 200
# Bounds on the work a small hostile file can cause (docs/platform.md, "Failure modes").
MAX_CELLS = 100_000  # `tasrp run --max-cells` raises it
MAX_ALIAS_NODES = 10_000  # YAML nodes that aliases may add to the document's own
MAX_DEPTH = 32  # nesting of YAML collections (a spec needs 4)
# libyaml's loader where built (faster, docs/BENCHMARKS.md; it also caps nesting), else
# PyYAML's own.
_SafeLoader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
# Formats at most a few hundred characters of any value, however large or recursive.
_value_repr = reprlib.Repr()
_value_repr.maxlevel = 4
_value_repr.maxdict = _value_repr.maxlist = _value_repr.maxtuple = _value_repr.maxset = 8
_value_repr.maxstring = _value_repr.maxother = _VALUE_REPR_LIMIT


class _Missing:
    def __repr__(self) -> str:
        return "nothing"


MISSING = _Missing()  # the `value` of a GridSpecError for a required key that is absent


class GridSpecError(ValueError):
    """A grid spec cannot be used: `path`, dotted `key`, the `value` given, what is `allowed`."""

    def __init__(self, path: str | Path, key: str, value: Any, allowed: str) -> None:
        self.path, self.key, self.value, self.allowed = str(path), key, value, allowed
        shown = _value_repr.repr(value)
        if len(shown) > _VALUE_REPR_LIMIT:
            shown = shown[: _VALUE_REPR_LIMIT - 3] + "..."
        super().__init__(f"{self.path}: key `{key}`: got {shown}; allowed: {allowed}")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


class GridAxes(_Strict):
    """The four axes; every value list is non-empty and free of duplicates."""

    algorithm: list[AlgorithmName] = Field(min_length=1)
    scenario: list[ScenarioName] = Field(default=["mixed"], min_length=1)
    noise: list[NoiseName] = Field(default=["clean"], min_length=1)
    seed: list[int] = Field(min_length=1)


class BaseSections(_Strict):
    """Field overrides per config section, checked field by field by `make_run_config`.

    `eval` and `train.total_env_steps` are absent on purpose: they live in the spec's
    `eval` and `budget` keys, so each value has exactly one place.
    """

    env: dict[str, Any] = Field(default_factory=dict)
    train: dict[str, Any] = Field(default_factory=dict)
    tasrp: dict[str, Any] = Field(default_factory=dict)
    trust_region: dict[str, Any] = Field(default_factory=dict)


class Budget(_Strict):
    """Training budget: environment transitions per run (all envs counted)."""

    total_env_steps: int


class GridSpec(_Strict):
    """A parsed grid spec (structure only; values are checked by `expand`)."""

    name: str = Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$", max_length=100)
    description: str = ""
    base: BaseSections = Field(default_factory=BaseSections)
    grid: GridAxes
    eval: dict[str, Any] = Field(default_factory=dict)
    budget: Budget
    max_attempts: int = Field(default=3, ge=1, le=100)


@dataclass(frozen=True)
class Cell:
    """One grid cell: its axis values and the validated config."""

    algorithm: str
    scenario: str
    noise: str
    seed: int
    config: RunConfig


@dataclass(frozen=True)
class Grid:
    """A loaded, fully validated grid: the spec, its source text and its cells."""

    path: str
    spec: GridSpec
    source: str
    cells: tuple[Cell, ...]

    @property
    def name(self) -> str:
        return self.spec.name


def load_grid(path: str | Path, max_cells: int = MAX_CELLS) -> Grid:
    """Read, parse and expand a grid spec file; raises GridSpecError on any problem."""
    return parse_grid(_read_text(Path(path)), path, max_cells)


def parse_grid(source: str, path: str | Path = "<string>", max_cells: int = MAX_CELLS) -> Grid:
    """Parse and expand grid-spec text (`path` names it in messages)."""
    spec = parse_spec(source, path)
    return Grid(path=str(path), spec=spec, source=source, cells=expand(spec, path, max_cells))


def _read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        reason = getattr(err, "strerror", None) or str(err)
        raise GridSpecError(
            path, "(file)", str(path), f"a readable UTF-8 YAML file ({reason})"
        ) from None


def _load_yaml(source: str, path: str | Path) -> Any:
    """`yaml.safe_load` (same tags and types), after checking the node graph (`_check_nodes`)
    before building it."""
    loader = _SafeLoader(source)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        _check_nodes(node, path)
        return loader.construct_document(node)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else "unknown position"
        problem = getattr(err, "problem", None) or str(err)
        raise GridSpecError(path, "(yaml)", where, f"valid YAML ({problem})") from None
    except GridSpecError:
        raise
    except (ValueError, TypeError, OverflowError) as err:  # e.g. a date like 2026-02-30
        reason = (str(err).splitlines() or [type(err).__name__])[0][:_VALUE_REPR_LIMIT]
        raise GridSpecError(path, "(yaml)", "a value", f"valid YAML values ({reason})") from None
    except RecursionError:  # PyYAML's own parser recurses per nesting level
        raise GridSpecError(
            path, "(yaml)", "nesting", f"at most {MAX_DEPTH} nested collections"
        ) from None
    finally:
        loader.dispose()


def _node_key(node: yaml.Node) -> str:
    return str(node.value)[:80] if isinstance(node, yaml.ScalarNode) else f"<{node.tag}>"


def _check_nodes(root: yaml.Node, path: str | Path) -> None:
    """Reject duplicate mapping keys (naming both lines), nesting deeper than MAX_DEPTH and
    aliases adding more than MAX_ALIAS_NODES nodes, visiting at most that many extra nodes."""
    stack: list[tuple[yaml.Node, str, int]] = [(root, "", 0)]
    seen: set[int] = set()
    visits = 0
    while stack:
        node, key, depth = stack.pop()
        visits += 1
        first_visit = id(node) not in seen
        seen.add(id(node))
        where = re.sub(r"\[\d+\]", "", key) or "(top level)"  # the key, not the indices
        if visits - len(seen) > MAX_ALIAS_NODES:
            raise GridSpecError(
                path, where, "aliases (*name)",
                f"aliases that expand to at most {MAX_ALIAS_NODES} more YAML nodes",
            )
        if depth > MAX_DEPTH:
            raise GridSpecError(path, where, "nesting", f"at most {MAX_DEPTH} nested collections")
        if isinstance(node, yaml.MappingNode):
            lines: dict[str, int] = {}
            for key_node, value_node in node.value:
                name = _node_key(key_node)
                dotted = f"{key}.{name}" if key else name
                line = key_node.start_mark.line + 1
                if first_visit and name != "<<" and name in lines:
                    raise GridSpecError(
                        path, dotted, f"repeated at lines {lines[name]} and {line}",
                        "each key once per mapping (a repeated key would silently win)",
                    )
                lines.setdefault(name, line)
                stack.append((value_node, dotted, depth + 1))
        elif isinstance(node, yaml.SequenceNode):
            stack.extend((item, f"{key}[{i}]", depth + 1) for i, item in enumerate(node.value))


def parse_spec(source: str, path: str | Path = "<string>") -> GridSpec:
    """YAML text -> GridSpec (structure, types, known keys, distinct axis values).

    Duplicate keys, alias bombs and deep nesting are refused before the document is built.
    """
    data = _load_yaml(source, path)
    if not isinstance(data, dict):
        raise GridSpecError(path, "(top level)", data, f"a mapping with keys {_fields(GridSpec)}")
    try:
        spec = GridSpec.model_validate(data)
    except ValidationError as err:
        raise _from_pydantic(path, err) from None
    _check_distinct_axes(spec, path)
    return spec


def _check_distinct_axes(spec: GridSpec, path: str | Path) -> None:
    for axis in AXES:
        values = getattr(spec.grid, axis)
        repeated = sorted(str(v) for v, n in Counter(values).items() if n > 1)
        if repeated:
            raise GridSpecError(
                path, f"grid.{axis}", values, f"distinct values (repeated: {', '.join(repeated)})"
            )


def _fields(model: type[BaseModel]) -> list[str]:
    return list(model.model_fields)


def _model_at(loc: tuple[Any, ...]) -> type[BaseModel] | None:
    """The pydantic model that owns the mapping at `loc` (a key path from the top)."""
    model: type[BaseModel] = GridSpec
    for part in loc:
        field = model.model_fields.get(part) if isinstance(part, str) else None
        annotation = field.annotation if field else None
        if not (isinstance(annotation, type) and issubclass(annotation, BaseModel)):
            return None
        model = annotation
    return model


def _from_pydantic(path: str | Path, err: ValidationError) -> GridSpecError:
    """The first pydantic error as a GridSpecError with a dotted key and the allowed values.

    An unknown key is reported before a missing one: a misspelt key causes both.
    """
    first = min(err.errors(), key=lambda e: e["type"] != "extra_forbidden")
    loc = tuple(first["loc"])
    key = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in loc).lstrip(".")
    kind = first["type"]
    if kind == "extra_forbidden":
        owner = _model_at(loc[:-1])
        allowed = f"a key among {_fields(owner)}" if owner else "no extra keys"
    elif kind == "missing":
        return GridSpecError(path, key, MISSING, "this key is required")
    elif kind == "literal_error":
        allowed = f"one of {first['ctx']['expected']}"
    elif kind == "string_pattern_mismatch":
        allowed = "letters, digits, '_', '.', '-' (starting with a letter or digit)"
    else:
        allowed = first["msg"].removeprefix("Input should be ").removeprefix("Value error, ")
    return GridSpecError(path, key, first.get("input"), allowed)


def expand(
    spec: GridSpec, path: str | Path = "<string>", max_cells: int = MAX_CELLS
) -> tuple[Cell, ...]:
    """Cartesian product of the axes -> validated cells (algorithm, scenario, noise, seed order).

    More than `max_cells` cells is refused before any is built.
    """
    sizes = {axis: len(getattr(spec.grid, axis)) for axis in AXES}
    if math.prod(sizes.values()) > max_cells:
        shape = " x ".join(f"{n} {axis}" for axis, n in sizes.items())
        raise GridSpecError(
            path, "grid", f"{shape} = {math.prod(sizes.values())} cells",
            f"at most {max_cells} cells (tasrp run --max-cells N raises the cap)",
        )
    train = spec.base.train
    if "total_env_steps" in train:
        raise GridSpecError(
            path, "base.train.total_env_steps", train["total_env_steps"],
            "no value here: the budget is set once, in budget.total_env_steps",
        )
    sections = {
        "env": spec.base.env,
        "train": {**train, "total_env_steps": spec.budget.total_env_steps},
        "tasrp": spec.base.tasrp,
        "trust_region": spec.base.trust_region,
        "eval": spec.eval,
    }
    cells = []
    axes = spec.grid
    for algorithm, scenario, noise, seed in itertools.product(
        axes.algorithm, axes.scenario, axes.noise, axes.seed
    ):
        try:
            config = make_run_config(algorithm, scenario, noise, seed, **sections)
        except ConfigError as err:
            raise GridSpecError(path, spec_key(err.key), err.value, err.allowed) from None
        cells.append(Cell(algorithm, scenario, noise, seed, config))
    return tuple(cells)


def spec_key(config_key: str) -> str:
    """Where a RunConfig field (dotted, as ConfigError names it) is set in a grid spec."""
    if config_key in AXES:
        return f"grid.{config_key}"
    if config_key == "train.total_env_steps":
        return "budget.total_env_steps"
    if config_key == "eval" or config_key.startswith("eval."):
        return config_key
    return f"base.{config_key}"


def spec_summary(grid: Grid) -> dict[str, Any]:
    """A JSON-able description of a grid: name, axes, number of cells."""
    return {
        "name": grid.name,
        "path": grid.path,
        "axes": {axis: list(getattr(grid.spec.grid, axis)) for axis in AXES},
        "cells": len(grid.cells),
        "max_attempts": grid.spec.max_attempts,
        "total_env_steps": grid.spec.budget.total_env_steps,
    }
