"""Configuration: one YAML file, one schema of frozen dataclasses.

The schema is the tree of frozen dataclasses rooted at :class:`CompanionConfig`; each section lives in its
own module under :mod:`companion.schema`.  Loading walks the YAML node tree (so every problem carries its
file and line) against the dataclass type hints and collects *every* problem before failing:

- unknown keys are rejected with their YAML path (``mpc.horizon_stepz``),
- wrong types are rejected (``int`` accepted where ``float`` is wanted, never ``bool`` for a number),
- ``version`` must equal :data:`CONFIG_VERSION`,
- a section's ``validate()`` method (if any) returns further problems as ``(key, message)`` pairs.

Keys that are absent take the dataclass default, so a site file may hold only what it changes; the shipped
``config/companion.yaml`` spells out every default (a test keeps it in step with the schema).

Units are in key names (``timeout_s``, ``rate_hz``); angles are radians unless the key says ``_deg``.
"""

from __future__ import annotations

import dataclasses
import math
import types
from pathlib import Path
from typing import Any, Literal, Union, get_args, get_origin, get_type_hints

import yaml

from companion.schema.autopilot import AutopilotConfig
from companion.schema.camera import CameraConfig
from companion.schema.forecast import ForecastConfig
from companion.schema.mission import MissionConfig
from companion.schema.mpc import MpcConfig
from companion.schema.recorder import RecorderConfig
from companion.schema.safety import SafetyConfig
from companion.schema.vision import VisionConfig

CONFIG_VERSION = 1


@dataclasses.dataclass(frozen=True)
class CompanionConfig:
    """Root of the configuration schema (``version`` plus one section per subsystem)."""

    version: int = CONFIG_VERSION
    forecast: ForecastConfig = ForecastConfig()
    mpc: MpcConfig = MpcConfig()
    vision: VisionConfig = VisionConfig()
    camera: CameraConfig = CameraConfig()
    autopilot: AutopilotConfig = AutopilotConfig()
    mission: MissionConfig = MissionConfig()
    safety: SafetyConfig = SafetyConfig()
    recorder: RecorderConfig = RecorderConfig()

    def validate(self) -> list[tuple[str, str]]:
        if self.version != CONFIG_VERSION:
            return [("version", f"unsupported config version {self.version}; this build reads {CONFIG_VERSION}")]
        return []


@dataclasses.dataclass(frozen=True)
class ConfigProblem:
    """One problem found in a config file: where (file, line, YAML path) and what."""

    file: str
    line: int | None
    path: str
    message: str

    def __str__(self) -> str:
        where = f"{self.file}:{self.line}" if self.line is not None else self.file
        return f"{where}: {self.path or '<root>'}: {self.message}"


class ConfigError(Exception):
    """Raised with the complete list of problems of a config file."""

    def __init__(self, problems: list[ConfigProblem]):
        self.problems = problems
        super().__init__("\n".join(str(p) for p in problems))

    def report(self, what: str) -> str:
        """The problem list as the CLI prints it: ``WHAT: N problem(s):`` then one indented line each."""
        return "\n".join([f"{what}: {len(self.problems)} problem(s):"] + [f"  {p}" for p in self.problems])


_MISSING = object()


class _Walker:
    def __init__(self, file: str):
        self.file = file
        self.problems: list[ConfigProblem] = []
        self._constructor = yaml.SafeLoader("")

    def problem(self, node: yaml.Node | None, path: str, message: str) -> None:
        line = node.start_mark.line + 1 if node is not None else None
        self.problems.append(ConfigProblem(self.file, line, path, message))

    def scalar(self, node: yaml.Node) -> Any:
        return self._constructor.construct_object(node, deep=True)

    def build(self, tp: Any, node: yaml.Node, path: str) -> Any:
        """Convert ``node`` to type ``tp``; on a problem record it and return ``_MISSING``."""
        origin = get_origin(tp)
        if dataclasses.is_dataclass(tp):
            return self.build_dataclass(tp, node, path)
        if origin in (Union, types.UnionType):
            args = [a for a in get_args(tp) if a is not type(None)]
            if isinstance(node, yaml.ScalarNode) and node.tag == "tag:yaml.org,2002:null":
                if type(None) in get_args(tp):
                    return None
                self.problem(node, path, "must not be null")
                return _MISSING
            if len(args) == 1:
                return self.build(args[0], node, path)
            self.problem(node, path, f"unsupported union type {tp}")
            return _MISSING
        if origin is Literal:
            value = self.scalar(node) if isinstance(node, yaml.ScalarNode) else _MISSING
            if value not in get_args(tp):
                choices = ", ".join(repr(a) for a in get_args(tp))
                self.problem(node, path, f"must be one of {choices}, got {value if value is not _MISSING else 'a collection'!r}")
                return _MISSING
            return value
        if origin is tuple:
            if not isinstance(node, yaml.SequenceNode):
                self.problem(node, path, f"must be a list, got {self._describe(node)}")
                return _MISSING
            args = get_args(tp)
            if len(args) == 2 and args[1] is Ellipsis:
                item_types = [args[0]] * len(node.value)
            else:
                if len(node.value) != len(args):
                    self.problem(node, path, f"must have exactly {len(args)} items, got {len(node.value)}")
                    return _MISSING
                item_types = list(args)
            items = [self.build(t, n, f"{path}[{i}]") for i, (t, n) in enumerate(zip(item_types, node.value))]
            return _MISSING if any(i is _MISSING for i in items) else tuple(items)
        if tp in (float, int, bool, str):
            if not isinstance(node, yaml.ScalarNode):
                self.problem(node, path, f"must be {tp.__name__}, got {self._describe(node)}")
                return _MISSING
            value = self.scalar(node)
            if tp is float and isinstance(value, (int, float)) and not isinstance(value, bool):
                value = float(value)
                if not math.isfinite(value):
                    self.problem(node, path, f"must be a finite number, got {value}")
                    return _MISSING
                return value
            if isinstance(value, tp) and not (tp is int and isinstance(value, bool)):
                return value
            self.problem(node, path, f"must be {tp.__name__}, got {type(value).__name__} {value!r}")
            return _MISSING
        self.problem(node, path, f"unsupported schema type {tp!r}")
        return _MISSING

    def build_dataclass(self, cls: type, node: yaml.Node, path: str) -> Any:
        if not isinstance(node, yaml.MappingNode):
            self.problem(node, path, f"must be a mapping, got {self._describe(node)}")
            return _MISSING
        hints = get_type_hints(cls)
        fields = {f.name: f for f in dataclasses.fields(cls)}
        values: dict[str, Any] = {}
        failed = False
        for key_node, value_node in node.value:
            key = key_node.value if isinstance(key_node, yaml.ScalarNode) else str(key_node)
            sub = f"{path}.{key}" if path else key
            if key not in fields:
                known = ", ".join(sorted(fields))
                self.problem(key_node, sub, f"unknown key (known keys: {known})")
                failed = True
                continue
            if key in values:
                self.problem(key_node, sub, "duplicate key")
                failed = True
                continue
            value = self.build(hints[key], value_node, sub)
            if value is _MISSING:
                failed = True
            else:
                values[key] = value
        # Build from the keys that were valid even if others were not, so that range rules are checked too
        # and every problem is reported in one pass.
        try:
            obj = cls(**values)
        except (TypeError, ValueError) as exc:
            self.problem(node, path, str(exc))
            return _MISSING
        validate = getattr(obj, "validate", None)
        if callable(validate):
            for key, message in validate():
                if any(p.path == (f"{path}.{key}" if path else key) for p in self.problems):
                    continue
                sub = f"{path}.{key}" if path else key
                self.problem(self._find(node, key), sub, message)
        return _MISSING if failed else obj

    @staticmethod
    def _find(node: yaml.MappingNode, key: str) -> yaml.Node:
        head = key.split(".")[0].split("[")[0]
        for k, v in node.value:
            if isinstance(k, yaml.ScalarNode) and k.value == head:
                return k
        return node

    @staticmethod
    def _describe(node: yaml.Node) -> str:
        if isinstance(node, yaml.MappingNode):
            return "a mapping"
        if isinstance(node, yaml.SequenceNode):
            return "a list"
        return f"{node.value!r}"


def _validate_tree(obj: Any, path: str, file: str, problems: list[ConfigProblem]) -> None:
    """Run ``validate()`` on a dataclass tree built from defaults (no YAML nodes, so no line numbers)."""
    validate = getattr(obj, "validate", None)
    if callable(validate):
        for key, message in validate():
            problems.append(ConfigProblem(file, None, f"{path}.{key}" if path else key, message))
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            _validate_tree(value, f"{path}.{f.name}" if path else f.name, file, problems)


def loads_config(text: str, file: str = "<string>") -> CompanionConfig:
    """Parse YAML text into a :class:`CompanionConfig`; raise :class:`ConfigError` with every problem."""
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = mark.line + 1 if mark is not None else None
        raise ConfigError([ConfigProblem(file, line, "", f"not valid YAML: {getattr(exc, 'problem', exc)}")]) from None
    if root is None:
        raise ConfigError([ConfigProblem(file, None, "", "empty file (at least `version: 1` is required)")])
    walker = _Walker(file)
    has_version = isinstance(root, yaml.MappingNode) and any(
        isinstance(k, yaml.ScalarNode) and k.value == "version" for k, _ in root.value
    )
    if isinstance(root, yaml.MappingNode) and not has_version:
        walker.problem(root, "version", f"missing (this build reads version {CONFIG_VERSION})")
    config = walker.build(CompanionConfig, root, "")
    if walker.problems or config is _MISSING:
        raise ConfigError(walker.problems)
    # Sections left at their defaults were not walked; validate them too.
    problems: list[ConfigProblem] = []
    _validate_tree(config, "", file, problems)
    seen = {(p.path, p.message) for p in walker.problems}
    problems = [p for p in problems if (p.path, p.message) not in seen]
    if problems:
        raise ConfigError(problems)
    return config


def load_config(path: str | Path) -> CompanionConfig:
    """Read and parse a config file; unreadable files raise :class:`ConfigError` naming the file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError([ConfigProblem(str(path), None, "", f"cannot read: {exc}")]) from None
    return loads_config(text, str(path))


def default_config_path() -> Path:
    """The shipped defaults, ``config/companion.yaml`` at the repository root."""
    return Path(__file__).resolve().parent.parent / "config" / "companion.yaml"


def to_plain(obj: Any) -> Any:
    """A dataclass tree as plain dicts/lists (for dumping defaults and for the flight record)."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple):
        return [to_plain(v) for v in obj]
    return obj


__all__ = [
    "CONFIG_VERSION",
    "CompanionConfig",
    "ConfigError",
    "ConfigProblem",
    "default_config_path",
    "load_config",
    "loads_config",
    "to_plain",
]
