"""Fuzz the API from its own OpenAPI spec (schemathesis): no 5xx, responses match the spec.

Driven through hypothesis directly: schemathesis' pytest plugin does not load under pytest 9.
"""

from __future__ import annotations

import httpx
import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis.config._checks import PositiveDataAcceptanceConfig

EXAMPLES = 12  # per operation; bounded so the suite stays quick
# A schema cannot say "a ROS bag" or "inside the run": besides the usual statuses, a
# schema-valid request may meet the domain's documented refusals (413, 415, 422).
ACCEPTABLE = ["2xx", "3xx", "401", "403", "404", "409", "413", "415", "422", "429"]


def test_every_operation_conforms_to_the_spec(live_server, log_file):
    base, tokens = live_server
    headers = {"Authorization": f"Bearer {tokens['admin']}"}
    with log_file.open("rb") as f:  # one real run, so generated ids can hit something
        httpx.post(f"{base}/api/v1/runs", headers=headers, files={"file": ("a.bag", f)}, timeout=60)
    spec = schemathesis.openapi.from_url(f"{base}/openapi.json")
    spec.config.checks.positive_data_acceptance = PositiveDataAcceptanceConfig(
        expected_statuses=ACCEPTABLE
    )
    operations = [result.ok() for result in spec.get_all_operations()]
    assert len(operations) >= 15

    for operation in operations:

        @given(case=operation.as_strategy())
        @settings(
            max_examples=EXAMPLES,
            deadline=None,
            database=None,
            suppress_health_check=list(HealthCheck),
        )
        def check(case) -> None:
            case.call_and_validate(headers=headers)

        check()
