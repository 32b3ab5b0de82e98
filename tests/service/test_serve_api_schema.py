"""A property-based run of the whole API from its OpenAPI schema (schemathesis).

Every operation is called with requests generated from the schema, valid ones and broken
ones (wrong types, missing or extra keys), with the token, through the service's own
application; no call may get a server error (5xx) or an answer that is not JSON.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from schemathesis.generation import GenerationMode

from tests.service.serve_fixtures import AUTH, HOST, PORT, served, shipped


def _send(client: TestClient, case: Any) -> Any:
    """One generated request through the test client (requests-style arguments mapped)."""
    kwargs = case.as_transport_kwargs(base_url=f"http://{HOST}:{PORT}", headers=AUTH)
    kwargs.pop("cookies", None)
    if "data" in kwargs:
        kwargs["content"] = kwargs.pop("data")
    return client.request(**kwargs)


def test_no_call_gets_a_server_error(tmp_path: Path) -> None:
    with served(shipped("small"), tmp_path) as (_, client):
        schema = schemathesis.openapi.from_dict(client.get("/openapi.json").json())
        labels = []
        for result in schema.get_all_operations():
            operation = result.ok()
            labels.append(operation.label)
            strategy = operation.as_strategy(
                generation_mode=GenerationMode.POSITIVE
            ) | operation.as_strategy(generation_mode=GenerationMode.NEGATIVE)

            @given(case=strategy)
            @settings(
                max_examples=30,
                deadline=None,
                database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
            )
            def call(case: Any) -> None:
                response = _send(client, case)
                assert response.status_code < 500, (case.method, case.path, response.text)
                response.json()

            call()
        assert "POST /api/emergency-stop" in labels
        assert "PATCH /api/parameters" in labels
