"""Reading protocol files: strict YAML, schema validation, and the registries names are checked against.

:func:`load_protocol` is what ``teleop-study protocol validate`` and ``study create`` call. Checkpoint
files are checked only when a ``checkpoint_dir`` is given (``protocol validate --check-files``,
``study create`` by default), so the shipped thesis protocols validate on a clone that has no trained
weights yet, while a study is never created against weights that are missing.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from server.protocols.schema import KnownNames, MapInfo, Protocol, ProtocolError, TaskInfo

#: Modules whose import registers the built-in tasks, robots and action maps.
PLUGIN_MODULES = ("server.sim.tasks", "server.sim.robots", "models")


def registered_names() -> KnownNames:
    """The tasks, robots and action maps registered once the built-in plug-in packages are imported."""
    import importlib

    for module in PLUGIN_MODULES:
        importlib.import_module(module)
    from models.base import ACTION_MAPS, make_action_map
    from server.sim.robots import robot_names
    from server.sim.tasks import TASKS

    tasks = {name: TaskInfo(time_limit_s=float(TASKS.get(name).time_limit_s)) for name in TASKS.names()}
    maps: dict[str, MapInfo] = {}
    for name in ACTION_MAPS.names():
        cls = ACTION_MAPS.get(name)
        fields = frozenset(f.name for f in dataclasses.fields(cls.config_class))

        def build(config: dict[str, Any], cls: type = cls, name: str = name) -> object:
            from models.base import coerce_config

            return coerce_config(cls.config_class, config, name)

        needs = cls.requires_checkpoint
        fixed = None
        if not needs:

            def fixed(robot: str, config: dict[str, Any], name: str = name) -> int:
                return make_action_map(name, robot, config).n_modes

        runtime = getattr(cls, "runtime_fields", None) if needs else None
        maps[name] = MapInfo(
            config_fields=fields,
            needs_checkpoint=needs,
            build_config=build,
            fixed_modes=fixed,
            runtime_fields=frozenset(runtime) if runtime is not None else None,
        )
    return KnownNames(tasks=tasks, robots=frozenset(robot_names()), maps=maps)


class _StrictLoader(yaml.SafeLoader):
    """Safe YAML that refuses a key written twice in one mapping (anchors and ``<<`` merges still work)."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        seen: set[Any] = set()
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                continue
            key = self.construct_object(key_node, deep=True)
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    "while reading a mapping", node.start_mark, f"key {key!r} appears twice", key_node.start_mark
                )
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


class ProtocolYamlError(ProtocolError):
    """A protocol's text is not YAML, or not a mapping.

    Attributes:
        line: The 1-based line the parser stopped at, when it says.
    """

    def __init__(self, message: str, *, line: int | None = None) -> None:
        super().__init__(message)
        self.line = line


def read_yaml(text: str, *, source: str = "<protocol>") -> dict[str, Any]:
    """Parse protocol YAML into a mapping; malformed YAML raises :class:`ProtocolYamlError`."""
    try:
        data = yaml.load(text, Loader=_StrictLoader)  # noqa: S506 (a SafeLoader subclass)
    except yaml.YAMLError as exc:
        raise ProtocolYamlError(f"{source}: not valid YAML: {exc}", line=_error_line(exc, text)) from None
    if not isinstance(data, dict):
        raise ProtocolYamlError(f"{source}: a protocol must be a YAML mapping, got {type(data).__name__}", line=1)
    return data


def _error_line(exc: yaml.YAMLError, text: str) -> int | None:
    """Where the parser stopped; where the unclosed construct began when it stopped at the end."""
    problem, context = getattr(exc, "problem_mark", None), getattr(exc, "context_mark", None)
    if problem is not None and context is not None and problem.index >= len(text.rstrip()):
        problem = context
    mark = problem or context
    return mark.line + 1 if mark is not None else None


def validation_entries(exc: ValidationError) -> list[tuple[tuple[str | int, ...], str]]:
    """Each problem as (field location, message): pydantic's union tags and "Value error, " dropped."""
    return [
        (
            tuple(part for part in error["loc"] if not _is_union_tag(part)),
            error["msg"].removeprefix("Value error, "),
        )
        for error in exc.errors(include_url=False)
    ]


def field_path(location: tuple[str | int, ...]) -> str:
    """``blocks.0.test.time_limit_s``, or ``(top level)`` for the whole protocol."""
    return ".".join(str(part) for part in location) or "(top level)"


def format_validation_error(exc: ValidationError, source: str) -> str:
    """One line per problem: ``<field path>: <message>``."""
    lines = [f"  {field_path(location)}: {message}" for location, message in validation_entries(exc)]
    count = len(lines)
    return f"{source}: invalid protocol ({count} problem{'s' if count != 1 else ''}):\n" + "\n".join(lines)


def _is_union_tag(part: object) -> bool:
    # pydantic inserts the union member or validator name into the location; they are noise here.
    return isinstance(part, str) and (part.startswith("function-") or part in ("Counterbalance", "Surveys"))


def parse_protocol(
    data: dict[str, Any] | str,
    *,
    source: str = "<protocol>",
    names: KnownNames | None = None,
    checkpoint_dir: Path | None = None,
) -> Protocol:
    """Validate a protocol given as a mapping or YAML text.

    Args:
        data: The parsed mapping, or YAML text.
        source: Named in error messages (usually the file path).
        names: Registries to check names against; defaults to :func:`registered_names`.
        checkpoint_dir: When given, every ``checkpoint:`` must exist (relative paths under it).
    """
    if isinstance(data, str):
        data = read_yaml(data, source=source)
    try:
        return validate_mapping(data, names=names, checkpoint_dir=checkpoint_dir)
    except ValidationError as exc:
        raise ProtocolError(format_validation_error(exc, source)) from None


def validate_mapping(
    data: dict[str, Any], *, names: KnownNames | None = None, checkpoint_dir: Path | None = None
) -> Protocol:
    """The protocol of a parsed mapping, checked against the registries; raises pydantic's
    ``ValidationError`` (:func:`parse_protocol` turns it into the command line's message)."""
    context = {"names": names if names is not None else registered_names(), "checkpoint_dir": checkpoint_dir}
    return Protocol.model_validate(data, context=context)


def load_protocol(
    path: str | Path, *, names: KnownNames | None = None, checkpoint_dir: Path | None = None
) -> tuple[Protocol, str]:
    """Read and validate a protocol file; returns the protocol and its source text."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ProtocolError(f"cannot read protocol {str(path)!r}: {exc.strerror or exc}") from None
    return parse_protocol(text, source=str(path), names=names, checkpoint_dir=checkpoint_dir), text


def snapshot(protocol: Protocol) -> dict[str, Any]:
    """The JSON-ready form stored with a study (defaults resolved, labels assigned)."""
    return protocol.model_dump(mode="json")


def from_snapshot(data: dict[str, Any]) -> Protocol:
    """Rebuild a stored protocol without checking names against today's registries."""
    return Protocol.model_validate(data)
