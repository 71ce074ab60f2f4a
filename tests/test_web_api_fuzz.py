"""Fuzz the REST API's OpenAPI schema with schemathesis: no request may cause a 5xx.

Every operation of the schema gets generated requests; they go to the ASGI app directly,
authenticated as an admin so that they reach past the login checks.
"""

from __future__ import annotations

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings

from server.services import accounts
from tests.e2e.support import build_app, make_settings

PASSWORD = "fuzzing password 123"


@pytest.fixture(scope="module")
def api(tmp_path_factory):
    app = build_app(make_settings(tmp_path_factory.mktemp("fuzz")))
    with app.state.session_factory() as db:
        user = accounts.create_user(db, username="fuzzer", role="admin", password=PASSWORD, actor="test")
        token, _ = accounts.issue_token(db, user, ttl_s=3600)
    app.state.fuzz_token = token
    return app


def test_no_request_causes_a_server_error(api):
    schema = schemathesis.openapi.from_asgi("/openapi.json", api)
    headers = {"Authorization": f"Bearer {api.state.fuzz_token}"}
    operations = [result.ok() for result in schema.get_all_operations()]
    assert len(operations) > 10, "the schema lists the REST API's operations"
    for operation in operations:

        @given(case=operation.as_strategy())
        @settings(max_examples=15, deadline=None, suppress_health_check=list(HealthCheck), database=None)
        def call(case):
            response = case.call(headers=headers)
            assert response.status_code < 500, f"{case.method} {case.formatted_path} -> {response.status_code}"

        call()
