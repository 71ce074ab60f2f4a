"""A protocol's problems at their YAML lines, for editors that show the text (the study builder).

:func:`diagnose` validates exactly as ``teleop-study protocol validate`` does (the same loader,
registries and messages, :mod:`server.protocols.loading`) and maps each pydantic error location
(``blocks.0.test.time_limit_s``) back to the line of the YAML text it came from, through the nodes
PyYAML composes (each carries its start mark). A location that names a missing key points at the
mapping that lacks it; an unknown key points at that key.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import yaml
from pydantic import ValidationError

from server.protocols.loading import ProtocolYamlError, field_path, read_yaml, validate_mapping, validation_entries
from server.protocols.schema import KnownNames, Protocol

_UNKNOWN_KEYS = re.compile(r"^unknown field\(s\) ((?:'[^']*'(?:, )?)+);")


@dataclass(frozen=True)
class Problem:
    """One problem of a protocol text.

    Attributes:
        line: 1-based line of the text it is at; None when it concerns the whole file.
        path: The field path, as the command line prints it (``blocks.0.task``, ``(top level)``,
            ``(YAML)`` for a text that does not parse).
        message: The reason, as the command line prints it.
    """

    line: int | None
    path: str
    message: str


@dataclass(frozen=True)
class Diagnosis:
    """The outcome of :func:`diagnose`: the protocol when it is valid, else its problems."""

    protocol: Protocol | None
    problems: list[Problem] = field(default_factory=list)

    @property
    def valid(self) -> bool:
        return self.protocol is not None


def diagnose(text: str, *, names: KnownNames | None = None, checkpoint_dir: Path | None = None) -> Diagnosis:
    """Validate protocol YAML text; every problem carries its line and field path.

    Args:
        text: The protocol file's text.
        names: Registries to check names against; defaults to the registered plug-ins.
        checkpoint_dir: When given, every ``checkpoint:`` must exist under it.
    """
    try:
        data = read_yaml(text, source="protocol")
    except ProtocolYamlError as exc:
        return Diagnosis(None, [Problem(exc.line, "(YAML)", str(exc).removeprefix("protocol: "))])
    try:
        return Diagnosis(validate_mapping(data, names=names, checkpoint_dir=checkpoint_dir))
    except ValidationError as exc:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
        problems = [
            Problem(line_of(root, location, message), field_path(location), message)
            for location, message in validation_entries(exc)
        ]
        return Diagnosis(None, sorted(problems, key=lambda p: (p.line or 0, p.path)))


def line_of(root: yaml.Node, location: tuple[str | int, ...], message: str = "") -> int:
    """The 1-based line of the node at ``location`` (the deepest one that exists)."""
    node, line = root, root.start_mark.line + 1
    for part in location:
        child = _child(node, part)
        if child is None:
            break
        key_line, node = child
        line = key_line
    unknown = _UNKNOWN_KEYS.match(message)
    if unknown and isinstance(node, yaml.MappingNode):
        first = re.findall(r"'([^']*)'", unknown.group(1))[0]
        child = _child(node, first)
        if child is not None:
            line = child[0]
    return line


def _child(node: yaml.Node, part: str | int) -> tuple[int, yaml.Node] | None:
    """(line of the key or item, the value node) of ``node[part]``, or None."""
    if isinstance(node, yaml.MappingNode):
        for key, value in node.value:
            if isinstance(key, yaml.ScalarNode) and key.value == str(part):
                return key.start_mark.line + 1, value
    if isinstance(node, yaml.SequenceNode) and isinstance(part, int) and 0 <= part < len(node.value):
        item = node.value[part]
        return item.start_mark.line + 1, item
    return None


@dataclass(frozen=True)
class CheckpointSlot:
    """A place in the text where a map that runs on trained weights names (or lacks) its checkpoint.

    The edit that puts a file there replaces characters ``start:end`` of the text with
    ``template.format(file=<quoted file name>)``; :func:`fill_checkpoint` applies it.

    Attributes:
        path: The field path of the condition or practice (``blocks.0.conditions.2``).
        where: The same in words (``block pick_place, condition scl``).
        line: 1-based line of its ``checkpoint:`` key, else of its ``map:`` key.
        map: The action map.
        robot: The robot it runs on (the block's, else the protocol's).
        current: The checkpoint it names now, if any.
    """

    path: str
    where: str
    line: int
    map: str
    robot: str | None
    current: str | None
    start: int
    end: int
    template: str


def checkpoint_slots(text: str, learned_maps: set[str] | frozenset[str]) -> list[CheckpointSlot]:
    """Every condition and practice of ``text`` whose map is in ``learned_maps`` (a text that does
    not parse has none)."""
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.YAMLError:
        return []
    if not isinstance(root, yaml.MappingNode):
        return []
    robot = _scalar(root, "robot")
    slots: list[CheckpointSlot] = []
    designs: list[tuple[tuple[str | int, ...], yaml.Node, str]] = [((), root, "")]
    cohorts = _value(root, "cohorts")
    for k, cohort in enumerate(cohorts.value if isinstance(cohorts, yaml.SequenceNode) else []):
        designs.append((("cohorts", k), cohort, f"cohort {_scalar(cohort, 'name') or k}, "))
    for prefix, design, words in designs:
        practice = _value(design, "practice")
        if practice is not None:
            slots += _slot(practice, (*prefix, "practice"), f"{words}practice", _scalar(practice, "robot") or robot, learned_maps)
        blocks = _value(design, "blocks")
        for i, block in enumerate(blocks.value if isinstance(blocks, yaml.SequenceNode) else []):
            conditions = _value(block, "conditions")
            block_robot = _scalar(block, "robot") or robot
            for j, condition in enumerate(conditions.value if isinstance(conditions, yaml.SequenceNode) else []):
                name = _scalar(condition, "name") or _scalar(condition, "map")
                where = f"{words}block {_scalar(block, 'id') or i}, condition {name}"
                slots += _slot(condition, (*prefix, "blocks", i, "conditions", j), where, block_robot, learned_maps)
    return slots


def fill_checkpoint(text: str, slot: CheckpointSlot, file: str) -> str:
    """``text`` with ``slot`` naming ``file`` (quoted when it is not a plain YAML word)."""
    quoted = file if re.fullmatch(r"[A-Za-z0-9_][A-Za-z0-9_./-]*", file) else '"' + file.replace("\\", "\\\\").replace('"', '\\"') + '"'
    return text[: slot.start] + slot.template.format(file=quoted) + text[slot.end :]


def _slot(node: yaml.Node, location: tuple, where: str, robot: str | None, learned: set[str] | frozenset[str]) -> list[CheckpointSlot]:
    map_name = _scalar(node, "map")
    if map_name not in learned or not isinstance(node, yaml.MappingNode):
        return []
    path = ".".join(map(str, location))
    for key, value in node.value:
        if isinstance(key, yaml.ScalarNode) and key.value == "checkpoint" and isinstance(value, yaml.ScalarNode):
            return [CheckpointSlot(path, where, key.start_mark.line + 1, map_name, robot, value.value or None,
                                   value.start_mark.index, value.end_mark.index, "{file}")]
    map_key, map_value = next((k, v) for k, v in node.value if isinstance(k, yaml.ScalarNode) and k.value == "map")
    at = map_value.end_mark.index
    template = ", checkpoint: {file}" if node.flow_style else "\n" + " " * map_key.start_mark.column + "checkpoint: {file}"
    return [CheckpointSlot(path, where, map_key.start_mark.line + 1, map_name, robot, None, at, at, template)]


def _value(node: yaml.Node, key: str) -> yaml.Node | None:
    child = _child(node, key)
    return child[1] if child is not None else None


def _scalar(node: yaml.Node, key: str) -> str | None:
    value = _value(node, key)
    return value.value if isinstance(value, yaml.ScalarNode) else None
