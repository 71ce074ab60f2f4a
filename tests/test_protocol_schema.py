"""The JSON Schema of the protocol format: generated from the models, shipped, complete, and
agreeing with every shipped protocol (``teleop-study protocol schema``)."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import jsonschema_rs
import pytest

from server.protocols.json_schema import MODELINE, SCHEMA_FILE, protocol_json_schema, schema_text, shipped_schema_text
from server.protocols.loading import read_yaml

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = sorted((ROOT / "study_protocols").glob("*.yaml"))


def validator():
    return jsonschema_rs.validator_for(protocol_json_schema())


def test_the_shipped_schema_file_is_the_generated_one():
    # A field added to (or changed in) the models without regenerating the file fails here.
    assert shipped_schema_text() == schema_text(), (
        f"server/protocols/{SCHEMA_FILE} is stale; run: teleop-study protocol schema --out server/protocols/{SCHEMA_FILE}"
    )


def test_the_schema_ships_as_package_data():
    package_data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    assert SCHEMA_FILE in package_data["server.protocols"]


def _properties(schema: dict):
    yield "Protocol", schema["properties"]
    for name, definition in schema["$defs"].items():
        yield name, definition.get("properties", {})


def test_every_field_has_a_description():
    missing = [f"{model}.{field}" for model, properties in _properties(protocol_json_schema())
               for field, spec in properties.items() if not spec.get("description", "").strip()]
    assert missing == [], f"fields without Field(description=...): {', '.join(missing)}"


def test_time_fields_state_their_unit():
    for model, properties in _properties(protocol_json_schema()):
        for field, spec in properties.items():
            if field.endswith("_s"):
                assert "[s]" in spec["description"], f"{model}.{field} does not say its unit"


@pytest.mark.parametrize("path", SHIPPED, ids=[p.name for p in SHIPPED])
def test_every_shipped_protocol_validates_against_the_schema_and_names_it(path):
    text = path.read_text(encoding="utf-8")
    assert text.splitlines()[0] == MODELINE
    assert (path.parent / MODELINE.split("$schema=", 1)[1]).resolve() == ROOT / "server" / "protocols" / SCHEMA_FILE
    errors = [f"{'/'.join(map(str, e.instance_path))}: {e.message}" for e in validator().iter_errors(read_yaml(text))]
    assert errors == []


def test_the_schema_refuses_what_the_models_refuse():
    data = read_yaml((ROOT / "study_protocols" / "demo.yaml").read_text())
    data["blocks"][0]["tset"] = {"trials": 1}
    data["blocks"][0]["test"]["time_limit_s"] = -5
    data["blocks"][0]["condition_order"] = "latin"
    paths = sorted("/".join(map(str, e.instance_path)) for e in validator().iter_errors(data))
    assert paths == ["blocks/0", "blocks/0/condition_order", "blocks/0/test/time_limit_s"]
    # Both shorthands the models accept are in the schema too.
    data = read_yaml((ROOT / "study_protocols" / "demo.yaml").read_text())
    data["blocks"][0]["condition_order"] = {"scheme": "fixed_first", "first": 1}
    data["blocks"][0]["surveys"] = ["likert"]
    assert validator().is_valid(data)


def test_the_command_prints_and_writes_the_schema(tmp_path):
    run = [sys.executable, "-m", "server.cli", "protocol", "schema"]
    printed = subprocess.run(run, capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert printed.returncode == 0, printed.stderr
    assert json.loads(printed.stdout) == protocol_json_schema()
    out = tmp_path / "schema.json"
    written = subprocess.run([*run, "--out", str(out)], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert written.returncode == 0 and out.read_text() == schema_text()
    refused = subprocess.run([*run, "--out", str(tmp_path / "missing" / "s.json")], capture_output=True, text=True,
                             cwd=ROOT, timeout=120)
    assert refused.returncode == 2 and "error: cannot write the schema to" in refused.stderr
