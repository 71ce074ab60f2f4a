"""The JSON Schema of the protocol format, generated from the pydantic models.

Editors with YAML-schema support (VS Code's YAML extension, JetBrains IDEs) complete and check a
protocol file as it is typed when its first line is the modeline::

    # yaml-language-server: $schema=../server/protocols/protocol.schema.json

The schema ships in the package next to this module (:data:`SCHEMA_FILE`); ``teleop-study protocol
schema`` prints it, and ``--out`` rewrites it after a model changes (a test fails until it does).
The schema checks the structure only: whether a task, robot, map or checkpoint exists is checked by
``teleop-study protocol validate`` against the registries.
"""

from __future__ import annotations

import json
from importlib import resources
from typing import Any

from server.protocols.schema import Protocol

SCHEMA_FILE = "protocol.schema.json"
#: The modeline that points an editor at the shipped schema, for files in ``study_protocols/``.
MODELINE = f"# yaml-language-server: $schema=../server/protocols/{SCHEMA_FILE}"
JSON_SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"


def protocol_json_schema() -> dict[str, Any]:
    """The protocol format as a JSON Schema (draft 2020-12) dictionary."""
    schema = Protocol.model_json_schema(mode="validation")
    return {"$schema": JSON_SCHEMA_DIALECT, "title": "teleop-study protocol", **{k: v for k, v in schema.items() if k != "title"}}


def schema_text() -> str:
    """The schema as the shipped file holds it: indented JSON with a final newline."""
    return json.dumps(protocol_json_schema(), indent=2, ensure_ascii=False) + "\n"


def shipped_schema_text() -> str:
    """The schema file installed with the package."""
    return resources.files("server.protocols").joinpath(SCHEMA_FILE).read_text(encoding="utf-8")
