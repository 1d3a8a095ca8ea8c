"""Scenario files: YAML scenes whose fields may be samplers, and the seeded draw of
concrete scenes from them.

A scenario file is a scene (see :mod:`simgen.schema`) plus optional ``name``,
``description`` and ``seed`` keys. Any field may be written as

- a value: ``distance_mm: 550``
- a range: ``distance_mm: {range: [500, 600]}`` (uniform; integers if both ends are integers)
- a choice: ``spectrum: {choice: [white_led, d65]}`` (uniform over the options)

Each endpoint and option is checked against the field's constraints when the file is
loaded, so an impossible value is reported at once, with the file and the key.

Randomness: sample ``index`` of a scenario with seed ``seed`` draws from
``numpy.random.SeedSequence([seed, index])``; nothing else feeds it.
"""

from __future__ import annotations

import copy
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from moldsim.errors import ConfigError
from moldsim.yamlio import load_yaml_text, read_yaml
from simgen.schema import Scene

_META_KEYS = ("name", "description", "seed")
_SAMPLER_KEYS = ("range", "choice")

Path_ = tuple  # a path into the nested config: tuple of str keys / int indices


@dataclass(frozen=True)
class Sampler:
    path: Path_
    kind: str  # "range" | "choice"
    values: tuple
    integer: bool = False  # a range over an integer field draws integers (inclusive)

    def draw(self, rng: np.random.Generator):
        if self.kind == "choice":
            return copy.deepcopy(self.values[int(rng.integers(len(self.values)))])
        lo, hi = self.values
        if self.integer:
            return int(rng.integers(int(lo), int(hi) + 1))
        return float(rng.uniform(lo, hi))

    def endpoints(self) -> tuple:
        return self.values


@dataclass(frozen=True)
class Scenario:
    """A validated scenario: the raw scene tree with samplers, and where it came from."""

    source: str
    name: str
    description: str
    seed: int
    tree: dict
    samplers: tuple[Sampler, ...] = field(default=())

    def sample(self, index: int, seed: int | None = None) -> Scene:
        """The concrete scene of sample ``index`` (the scenario seed unless ``seed`` is given)."""
        rng = sample_rng(self.seed if seed is None else seed, index, "scene")
        tree = copy.deepcopy(self.tree)
        for s in self.samplers:
            _set(tree, s.path, s.draw(rng))
        return _validate(tree, self.source)

    def fixed(self) -> Scene:
        """The scene with every sampler at its first endpoint/option (for previews and checks)."""
        tree = copy.deepcopy(self.tree)
        for s in self.samplers:
            _set(tree, s.path, copy.deepcopy(s.values[0]))
        return _validate(tree, self.source)

    def as_dict(self) -> dict:
        out = {"name": self.name, "description": self.description, "seed": self.seed}
        out.update(copy.deepcopy(self.tree))
        return out


def sample_rng(seed: int, index: int, stream: str) -> np.random.Generator:
    """The generator of one named random stream of one sample.

    Streams ("scene", "layout", "noise", "render", ...) are independent, so adding draws
    to one never shifts another.
    """
    if seed < 0 or index < 0:
        raise ValueError("seed and index must be >= 0")
    key = [int(b) for b in stream.encode()]
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(index), *key]))


def load_scenario(path: str | Path, overrides: dict | None = None) -> Scenario:
    """Load and validate a scenario YAML file.

    Parameters
    ----------
    path : the YAML file.
    overrides : ``{"dotted.key": value}`` applied on top of the file (CLI ``--set``).

    Raises
    ------
    ConfigError
        One line naming the file and the key, for any unreadable file, unknown key,
        malformed sampler or impossible value.
    """
    path = Path(path)
    raw = read_yaml(path, "scenario file")
    if raw is None or raw == {}:
        warnings.warn(f"{path}: empty scenario: every field not given by --set is a default "
                      "(docs/scene-reference.md lists them)", stacklevel=2)
    return scenario_from_dict(raw if raw is not None else {}, source=str(path), overrides=overrides)


def scenario_from_dict(raw: Any, source: str = "<dict>", overrides: dict | None = None) -> Scenario:
    if not isinstance(raw, dict):
        raise ConfigError(f"{source}: a scenario must be a mapping of keys, got {type(raw).__name__}")
    raw = copy.deepcopy(raw)
    for key, value in (overrides or {}).items():
        _override(raw, key, value)
    name = raw.pop("name", Path(source).stem)
    description = raw.pop("description", "")
    seed = raw.pop("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise ConfigError(f"{source}: seed: must be an integer >= 0, got {seed!r}")
    samplers = tuple(_find_samplers(raw, (), source))
    base = copy.deepcopy(raw)
    for s in samplers:
        _set(base, s.path, copy.deepcopy(s.values[0]))
    _validate(base, source)
    # Every endpoint / option must be a valid value of its field on its own.
    for s in samplers:
        for v in s.endpoints():
            trial = copy.deepcopy(base)
            _set(trial, s.path, copy.deepcopy(v))
            _validate(trial, source, note=f" ({s.kind} value {v!r})")
    return Scenario(source=source, name=str(name), description=str(description), seed=seed,
                    tree=raw, samplers=samplers)


def parse_overrides(items: tuple[str, ...] | list[str]) -> dict:
    """Parse CLI ``--set key.path=value`` items; values are YAML (``3``, ``[1, 2]``, ``{range: [1, 2]}``)."""
    out = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--set {item}: expected KEY=VALUE, e.g. render.spp=64")
        key, _, value = item.partition("=")
        out[key.strip()] = load_yaml_text(value, f"--set {item}")
    return out


# --- helpers ---------------------------------------------------------------------------------

def _path_part(p: str):
    return int(p) if p.isdigit() else p


def _dotted(path: Path_) -> str:
    return ".".join(str(p) for p in path) if path else "<root>"


def _find_samplers(node, path: Path_, source: str):
    if isinstance(node, dict):
        keys = set(node)
        if keys & set(_SAMPLER_KEYS):
            if len(keys) != 1:
                raise ConfigError(f"{source}: {_dotted(path)}: a sampler has exactly one key, 'range' or 'choice'")
            kind = next(iter(keys))
            values = node[kind]
            if not isinstance(values, list) or not values:
                raise ConfigError(f"{source}: {_dotted(path)}.{kind}: must be a non-empty list")
            if kind == "range":
                ok = len(values) == 2 and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)
                if not ok:
                    raise ConfigError(f"{source}: {_dotted(path)}.range: must be [low, high] numbers")
                if values[0] > values[1]:
                    raise ConfigError(f"{source}: {_dotted(path)}.range: low {values[0]} > high {values[1]}")
            yield Sampler(path=path, kind=kind, values=tuple(values), integer=_is_int_field(path))
            return
        for k, v in node.items():
            yield from _find_samplers(v, path + (k,), source)
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _find_samplers(v, path + (i,), source)


def _is_int_field(path: Path_) -> bool:
    """Whether the schema field at ``path`` is an integer (so a range draws integers)."""
    import typing

    from pydantic import BaseModel

    model: typing.Any = Scene
    ann: typing.Any = None
    for p in path:
        if isinstance(p, int):
            args = [a for a in typing.get_args(ann) if a is not Ellipsis]
            ann = args[0] if args else None
        elif isinstance(model, type) and issubclass(model, BaseModel) and p in model.model_fields:
            ann = model.model_fields[p].annotation
        else:
            return False
        model = ann
    return ann is int


def _set(tree, path: Path_, value):
    node = tree
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = value


def _override(tree: dict, key: str, value) -> None:
    """Apply one ``--set key.path=value``, creating missing mappings; one-line errors for a
    path through a value that is not a mapping or list, or past the end of a list."""
    path = tuple(_path_part(p) for p in key.split("."))
    node = tree
    for depth, p in enumerate(path):
        where = _dotted(path[:depth]) if depth else "the scenario"
        if isinstance(node, list):
            if not isinstance(p, int) or p >= len(node):
                raise ConfigError(f"--set {key}: {where} is a list of {len(node)} item(s); "
                                  f"{p!r} is not one of its indices (0..{len(node) - 1})")
        elif not isinstance(node, dict):
            raise ConfigError(f"--set {key}: {where} is a value ({node!r}), not a mapping with a key {p!r}")
        if depth == len(path) - 1:
            node[p] = value
        else:
            if isinstance(node, dict) and p not in node:
                node[p] = {}
            node = node[p]


def _validate(tree: dict, source: str, note: str = "") -> Scene:
    try:
        return Scene.model_validate(tree)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = _dotted(tuple(p for p in err["loc"] if not (isinstance(p, str) and p.startswith("function-"))))
        msg = err["msg"]
        if err["type"] == "extra_forbidden":
            msg = "unknown key"
        msg = msg.removeprefix("Value error, ")
        more = f" (+{len(exc.errors()) - 1} more)" if len(exc.errors()) > 1 else ""
        where = "" if loc == "<root>" else f"{loc}: "  # a whole-scene check names its fields itself
        raise ConfigError(f"{source}: {where}{msg}{note}{more}") from None
