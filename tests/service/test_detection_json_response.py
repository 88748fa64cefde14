"""``POST /v1/grasps`` bodies are serialised by orjson: the same JSON values as the stdlib writes."""

from __future__ import annotations

import json

import numpy as np
from e3grasp_client.grasps import Grasps
from e3grasp_client.rest_json import detection_json, result_from_json

from service.rest.schemas import DetectionJSONResponse


def _body() -> dict:
    rng = np.random.default_rng(3)
    grasps = Grasps.from_quaternions(
        np.sort(rng.uniform(0, 1, 50))[::-1],
        rng.uniform(0.01, 0.1, 50),
        rng.normal(0, 0.3, (50, 3)),
        rng.normal(size=(50, 4)),
    )
    return detection_json(
        grasps,
        model_id="e3gnet-s0@test",
        timings_ms={"decode": 0.1234567, "inference": 12.5, "total": 1e-7},
        warnings=["only 4.0% of depth pixels are valid"],
        options={"max_grasps": 50, "workspace": "auto", "roi": None, "depth_scale": 0.001},
        request_id="r-1",
        stamp=1765800000.123456,
    )


def test_the_body_parses_to_exactly_what_the_stdlib_json_gives() -> None:
    body = _body()
    sent = DetectionJSONResponse(body).body
    assert json.loads(sent) == json.loads(json.dumps(body))  # every float round-trips bit for bit
    parsed = result_from_json(json.loads(sent))
    np.testing.assert_array_equal(parsed.grasps.rotations, result_from_json(body).grasps.rotations)


def test_a_non_finite_float_becomes_null_instead_of_failing_the_response() -> None:
    body = _body()
    body["timings_ms"]["queue"] = float("nan")
    assert json.loads(DetectionJSONResponse(body).body)["timings_ms"]["queue"] is None
