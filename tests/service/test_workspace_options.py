"""Workspace and ranking options over REST and gRPC against the real server: same grasps, echoed, validated."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import Served
from e3grasp_client import GraspClient, GraspGrpcClient, InvalidRequest

OPTIONS = {"top_k": 10, "workspace": "auto", "rank": "geometry", "workspace_box": [-0.5, -0.5, 0.3, 0.5, 0.5, 1.0]}


def test_workspace_and_rank_travel_over_both_transports(server: Served, scene) -> None:
    rgb, depth, k = scene
    with GraspClient(server.url) as rest, GraspGrpcClient(server.target) as grpc_client:
        results = {"rest": rest.detect(rgb, depth, k, **OPTIONS), "grpc": grpc_client.detect(rgb, depth, k, **OPTIONS)}
        # A request that omits the field gets the default, auto, on both transports; "none" turns it off.
        omitted = {"rest": rest.detect(rgb, depth, k, top_k=10), "grpc": grpc_client.detect(rgb, depth, k, top_k=10)}
        off = rest.detect(rgb, depth, k, top_k=10, workspace="none")
    for name, result in results.items():
        assert result.options["workspace"] == "auto" and result.options["rank"] == "geometry", name
        assert result.options["workspace_box"] == OPTIONS["workspace_box"], name
        assert result.options["workspace_box_frame"] == "camera", name
        assert np.all(result.grasps.translations[:, 2] >= 0.3), name
    for name, result in omitted.items():
        assert result.options["workspace"] == "auto" and result.options["rank"] == "model", name
    assert off.options["workspace"] == "none"
    np.testing.assert_allclose(
        results["grpc"].grasps.as_graspnet_array(), results["rest"].grasps.as_graspnet_array(), atol=2e-6
    )


def test_auto_without_a_support_plane_warns_over_both_transports(server: Served) -> None:
    rng = np.random.default_rng(3)
    depth = rng.integers(400, 1000, size=(96, 160), dtype=np.uint16)  # no plane holds 15 % of the points
    rgb = np.full((96, 160, 3), 100, np.uint8)
    k = {"fx": 150.0, "fy": 150.0, "cx": 79.5, "cy": 47.5}
    with GraspClient(server.url) as rest, GraspGrpcClient(server.target) as grpc_client:
        for result in (
            rest.detect(rgb, depth, k, workspace="auto"),
            grpc_client.detect(rgb, depth, k, workspace="auto"),
        ):
            assert any("workspace auto" in w for w in result.warnings)


@pytest.mark.parametrize(
    ("options", "field"),
    [
        ({"workspace": "table"}, "options.workspace"),
        ({"rank": "best"}, "options.rank"),
        ({"workspace_box": [0, 0, 0, 1, 1]}, "options.workspace_box"),
        ({"workspace_box": [0, 0, 0, 1, 1, 1], "workspace_box_frame": "base"}, "options.workspace_box_frame"),
    ],
)
def test_bad_workspace_options_name_their_field(server: Served, scene, options: dict, field: str) -> None:
    rgb, depth, k = scene
    for client in (GraspClient(server.url), GraspGrpcClient(server.target)):
        with client, pytest.raises(InvalidRequest) as err:
            client.detect(rgb, depth, k, **options)
        assert err.value.field == field
