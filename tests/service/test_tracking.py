"""Grasp tracking in DetectStream (issue 16): the tracker on its own, then real servers on loopback.

In-process: matching, life cycle, filter, hysteresis, the registry's memory bound for 200 streams.
Against ``e3grasp serve`` (real gRPC over loopback, the real client):

* the random-init session server: untracked streams and unary calls are unchanged, tracked streams that
  end or are cancelled free their state, 200 concurrent tracked streams stay within the stated bound;
* a server with the bundled trained weights: a rendered 20-view moving-camera sequence with extrinsics
  (ids persist, base-frame positions stay put) and the bundled sample frame streamed 12 times with fresh
  depth noise (ids persist, the top grasp jitters a third as much as untracked).

The measured quality numbers are attached to the test report with ``record_testsuite_property``.
"""

from __future__ import annotations

import asyncio
import gc
import json
import queue
import subprocess
import sys
import time
import tracemalloc
from collections.abc import Iterator, Sequence
from pathlib import Path

import cv2
import grpc
import httpx
import numpy as np
import pytest
from conftest import REPO, Served, free_port
from e3grasp_client import Frame, GraspClient, GraspGrpcClient, Grasps, InvalidRequest
from e3grasp_client._grpc import STREAM_METHOD, build_payload, result_from_proto
from e3grasp_client._proto import grasp_pb2 as pb
from e3grasp_client._result import DetectResult
from e3grasp_client.wire import decode_request, encode_request, grasps_from_proto, grasps_to_proto
from scipy.spatial.transform import Rotation, Slerp

from service.tracking import GraspTracker, StreamTracking, TrackerConfig, TrackerRegistry, pose_distances
from service.tracking.tracker import _slerp_rotations

SAMPLE = REPO / "samples" / "scene_0000"
FLIP = np.array([1.0, -1.0, -1.0])


# ----------------------------------------------------------------------------------------------- helpers
def _scene_grasps(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """n well-separated grasps (4 cm grid): positions, rotations, scores."""
    rng = np.random.default_rng(seed)
    grid = np.stack(np.meshgrid(np.arange(8), np.arange(8), indexing="ij"), -1).reshape(-1, 2)[:n] * 0.04
    positions = np.column_stack([grid, np.full(n, 0.5)])
    return positions, Rotation.random(n, random_state=seed).as_matrix(), rng.uniform(0.2, 0.9, n)


def _observe(positions, rotations, scores, rng, sigma_m=0.002, sigma_rad=0.03, flip=True) -> Grasps:
    """One noisy detection of each grasp, random finger order, shuffled."""
    n = len(positions)
    noisy = (Rotation.from_matrix(rotations) * Rotation.from_rotvec(rng.normal(0, sigma_rad, (n, 3)))).as_matrix()
    if flip:
        noisy[rng.random(n) < 0.5] *= FLIP
    order = rng.permutation(n)
    return Grasps(scores[order], 0.05, (positions + rng.normal(0, sigma_m, (n, 3)))[order], noisy[order])


def _nearest(grasps: Grasps, positions: np.ndarray) -> np.ndarray:
    return np.linalg.norm(grasps.translations[:, None] - positions[None], axis=-1).argmin(axis=1)


def _persistence(results: Sequence[Grasps], k: int = 5) -> float:
    """Share of the confirmed top-k ids of each frame that are still present in the next frame."""
    kept = total = 0
    for now, nxt in zip(results[:-1], results[1:], strict=True):
        ids = now.track_ids[:k]
        ids = ids[ids > 0]
        kept += int(np.isin(ids, nxt.track_ids).sum())
        total += ids.size
    assert total > 0, "no confirmed ids in any top-k"
    return kept / total


def _jitter_m(positions: np.ndarray) -> float:
    """RMS distance of positions (F, 3) from their mean."""
    return float(np.sqrt(np.mean(np.sum((positions - positions.mean(axis=0)) ** 2, axis=1))))


def _lockstep(client: GraspGrpcClient, frames: Sequence[Frame]) -> list[DetectResult]:
    """Stream frames one at a time (the next leaves when the previous result is back), so none is
    dropped by latest-frame-wins; every result must be a success."""
    results: list[DetectResult] = []
    turn: queue.Queue[None] = queue.Queue()

    def requests() -> Iterator[Frame]:
        for frame in frames:
            yield frame
            turn.get(timeout=120)

    for result in client.stream(requests()):
        assert result.ok, result.error
        results.append(result)
        turn.put(None)
    assert [r.request_id for r in results] == [f.request_id for f in frames]
    return results


def _wait_for(predicate, timeout_s: float = 15.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.1)
    return predicate()


# --------------------------------------------------------------------------------- the tracker alone
def test_ids_are_confirmed_and_kept_through_noise_flips_and_shuffles():
    positions, rotations, scores = _scene_grasps(20, seed=1)
    rng = np.random.default_rng(0)
    tracker = GraspTracker(TrackerConfig(confirm_hits=2))
    first = tracker.update(_observe(positions, rotations, scores, rng))
    assert np.all(first.track_ids == 0) and np.all(first.ages == 1)  # tentative: no id reported yet
    ids_by_grasp = None
    for frame in range(2, 12):
        out = tracker.update(_observe(positions, rotations, scores, rng))
        assert np.all(out.ages == frame) and np.all(out.track_ids > 0)
        ids = np.empty(20, np.int64)
        ids[_nearest(out, positions)] = out.track_ids
        if ids_by_grasp is None:
            ids_by_grasp = ids
            assert len(set(ids.tolist())) == 20
        np.testing.assert_array_equal(ids, ids_by_grasp)
    # The filter averages the noise: the filtered positions are much closer to the truth than one frame.
    err = np.linalg.norm(out.translations - positions[_nearest(out, positions)], axis=1)
    assert err.mean() < 0.4 * 0.002 * np.sqrt(3)
    # Flipped observations are folded into the track's finger order before averaging, so each filtered
    # rotation stays near the truth (up to the two-finger symmetry) instead of between R and its flip.
    truth = _nearest(out, positions)
    angle = np.diag(pose_distances(out.translations, out.rotations, positions[truth], rotations[truth])[1])
    assert angle.max() < np.deg2rad(5), np.rad2deg(angle.max())


def test_life_cycle_births_misses_and_deaths():
    positions, rotations, scores = _scene_grasps(3, seed=2)
    rng = np.random.default_rng(1)
    tracker = GraspTracker(TrackerConfig(confirm_hits=2, max_misses=2))
    for _ in range(3):
        out = tracker.update(_observe(positions, rotations, scores, rng))
    ids = {int(i) for i in out.track_ids}
    assert len(ids) == 3 and 0 not in ids
    # Grasp 0 disappears for one frame (a miss below max_misses): it comes back with its id.
    tracker.update(_observe(positions[1:], rotations[1:], scores[1:], rng))
    assert len(tracker) == 3
    back = tracker.update(_observe(positions, rotations, scores, rng))
    assert {int(i) for i in back.track_ids} == ids
    # Two misses in a row kill it; the same grasp then gets a new (tentative, then new) id.
    for _ in range(2):
        tracker.update(_observe(positions[1:], rotations[1:], scores[1:], rng))
    assert len(tracker) == 2
    tracker.update(_observe(positions, rotations, scores, rng))
    again = tracker.update(_observe(positions, rotations, scores, rng))
    new_ids = {int(i) for i in again.track_ids}
    assert len(new_ids - ids) == 1 and len(new_ids & ids) == 2
    # A tentative track dies at its first miss.
    extra = Grasps([0.5], 0.05, [[0.5, 0.5, 0.5]], [np.eye(3)])
    tracker.update(Grasps.concatenate([_observe(positions, rotations, scores, rng), extra]))
    assert len(tracker) == 4
    tracker.update(_observe(positions, rotations, scores, rng))
    assert len(tracker) == 3


def test_gates_split_grasps_that_moved_or_turned_too_far():
    tracker = GraspTracker(TrackerConfig(gate_distance_m=0.02, gate_angle_deg=30.0))
    base = Grasps([0.8], 0.05, [[0.0, 0.0, 0.5]], [np.eye(3)])
    for _ in range(2):
        confirmed = tracker.update(base)
    assert confirmed.track_ids[0] > 0
    moved = Grasps([0.8], 0.05, [[0.025, 0.0, 0.5]], [np.eye(3)])  # 2.5 cm away: a different grasp
    assert tracker.update(moved).track_ids[0] == 0
    turned = Grasps([0.8], 0.05, [[0.0, 0.0, 0.5]], Rotation.from_euler("x", 40, degrees=True).as_matrix()[None])
    tracker.reset()
    for _ in range(2):
        tracker.update(base)
    assert tracker.update(turned).track_ids[0] == 0
    # The finger flip of the same grasp is the same grasp (the NMS metric is flip-aware).
    tracker.reset()
    for _ in range(2):
        kept = tracker.update(base).track_ids[0]
    assert tracker.update(base.flipped()).track_ids[0] == kept


def test_top_one_is_sticky_until_beaten_by_the_margin():
    rotations = np.stack([np.eye(3)] * 2)
    positions = [[0.0, 0.0, 0.5], [0.1, 0.0, 0.5]]
    tracker = GraspTracker(TrackerConfig(top_margin=0.05, min_gain=1.0))  # gain 1: scores are the raw ones
    first = tracker.update(Grasps([0.80, 0.70], 0.05, positions, rotations))
    top_id_point = first.translations[0].copy()
    # The other grasp becomes slightly better (by less than the margin): the top stays.
    for _ in range(3):
        out = tracker.update(Grasps([0.80, 0.84], 0.05, positions, rotations))
        np.testing.assert_allclose(out.translations[0], top_id_point)
        assert out.scores[0] < out.scores[1]
    # Beaten by more than the margin: the top changes, and then stays there.
    out = tracker.update(Grasps([0.80, 0.90], 0.05, positions, rotations))
    np.testing.assert_allclose(out.translations[0], positions[1])
    out = tracker.update(Grasps([0.83, 0.80], 0.05, positions, rotations))
    np.testing.assert_allclose(out.translations[0], positions[1])


def test_rotation_filter_is_slerp_and_metric_is_the_nms_one():
    r0 = Rotation.random(50, random_state=3)
    r1 = r0 * Rotation.from_rotvec(np.random.default_rng(3).normal(0, 0.4, (50, 3)))
    gains = np.linspace(0.0, 1.0, 50)
    ours = _slerp_rotations(r0.as_matrix(), r1.as_matrix(), gains)
    expected = np.stack(
        [Slerp([0, 1], Rotation.concatenate([r0[i], r1[i]]))(g).as_matrix() for i, g in enumerate(gains)]
    )
    np.testing.assert_allclose(ours, expected, atol=1e-9)
    geometry = pytest.importorskip("model.geometry")
    a, b = Rotation.random(7, random_state=4).as_matrix(), Rotation.random(9, random_state=5).as_matrix()
    distance, angle, flip = pose_distances(np.zeros((7, 3)), a, np.ones((9, 3)), b)
    np.testing.assert_allclose(distance, np.sqrt(3.0))
    np.testing.assert_allclose(angle, geometry.rotation_angle_between(a, b), atol=1e-9)  # what grasp_nms uses
    plain = geometry.rotation_angle_between(a, b, symmetric=False)
    flipped = geometry.rotation_angle_between(a, b * FLIP, symmetric=False)
    assert flip.any() and (~flip).any()
    np.testing.assert_allclose(angle, np.where(flip, flipped, plain), atol=1e-9)


def test_registry_bounds_200_tracked_streams_and_frees_them(record_testsuite_property):
    config = TrackerConfig(max_tracks=256)
    registry = TrackerRegistry(max_streams=200, config=config)
    per_stream = GraspTracker.max_nbytes(config)
    assert per_stream <= 42_240  # the stated bound (docs/tracking.md): 256 tracks x 160 B + array headers
    rng = np.random.default_rng(0)
    # Worst case per frame: many more grasps than a tracker may hold, all new each frame.
    frames = [
        Grasps(
            rng.uniform(0, 1, 300), 0.05, rng.uniform(-1, 1, (300, 3)), Rotation.random(300, random_state=i).as_matrix()
        )
        for i in range(2)
    ]
    gc.collect()
    tracemalloc.start()
    try:
        before = tracemalloc.take_snapshot()
        trackers = [registry.acquire() for _ in range(200)]
        assert all(t is not None for t in trackers)
        assert registry.acquire() is None  # the 201st stream is served untracked
        for tracker in trackers:
            for frame in frames:
                out = tracker.update(frame)
            assert len(tracker) == config.max_tracks and (out.ages > 0).sum() == config.max_tracks
        assert len(registry) == 200 and registry.nbytes <= registry.max_bytes == 200 * per_stream
        held = sum(s.size for s in tracemalloc.take_snapshot().compare_to(before, "filename") if s.size > 0)
        del out
        # Everything the trackers hold (arrays and Python objects) stays within 1.1 x the stated bound.
        record_testsuite_property("registry_200_streams_held_bytes", held)
        record_testsuite_property("registry_200_streams_bound_bytes", registry.max_bytes)
        assert held <= 1.1 * registry.max_bytes, (held, registry.max_bytes)
        for tracker in trackers:
            registry.release(tracker)
        assert len(registry) == 0 and registry.nbytes == 0
        del trackers, tracker
        gc.collect()
        left = sum(s.size for s in tracemalloc.take_snapshot().compare_to(before, "filename") if s.size > 0)
        assert left < 0.02 * held, (left, held)
    finally:
        tracemalloc.stop()


def _outcome(grasps: Grasps, extrinsics: np.ndarray | None = None):
    from model.types import DetectionResult, DetectOptions
    from service.core import DetectOutcome

    options = DetectOptions(extrinsics=extrinsics, base_frame_id="base")
    base = grasps.transformed(extrinsics, "base") if extrinsics is not None else None
    return DetectOutcome(DetectionResult(grasps, options, "test", grasps_base=base), "r", "camera", 0.0, 0.001)


def test_stream_tracking_base_frame_reset_and_refusal():
    positions, rotations, scores = _scene_grasps(6, seed=8)
    rng = np.random.default_rng(2)
    extrinsics = np.eye(4)
    extrinsics[:3, :3] = Rotation.from_euler("xyz", [170, 5, 80], degrees=True).as_matrix()
    extrinsics[:3, 3] = [0.3, -0.1, 0.6]
    registry = TrackerRegistry(max_streams=1)
    first, second = StreamTracking(registry), StreamTracking(registry)
    for _ in range(3):
        outcome = _outcome(_observe(positions, rotations, scores, rng, flip=False), extrinsics)
        first.apply(outcome)
    result = outcome.result
    assert np.all(result.grasps_base.track_ids > 0) and result.grasps_base.frame_id == "base"
    # Camera-frame grasps are the tracked base-frame ones mapped back, with the same ids.
    np.testing.assert_array_equal(result.grasps.track_ids, result.grasps_base.track_ids)
    back = result.grasps_base.transformed(np.linalg.inv(extrinsics), "camera")
    np.testing.assert_allclose(result.grasps.translations, back.translations, atol=1e-9)
    assert result.grasps.frame_id == "camera" and outcome.timings_ms["track"] > 0
    # The tracking frame changes (no extrinsics): the tracker resets and says so.
    outcome = _outcome(_observe(positions, rotations, scores, rng, flip=False))
    first.apply(outcome)
    assert any("tracking reset" in w for w in outcome.result.warnings)
    assert np.all(outcome.result.grasps.ages == 1)
    # The registry is full: the second stream is served untracked, with a warning, and holds nothing.
    assert not second.acquire()
    outcome = _outcome(_observe(positions, rotations, scores, rng))
    second.apply(outcome)
    assert any("tracking unavailable" in w for w in outcome.result.warnings)
    assert not outcome.result.grasps.track_ids.any() and len(registry) == 1
    first.close()
    first.close()  # idempotent
    second.close()
    assert len(registry) == 0 and StreamTracking(registry).acquire()


# -------------------------------------------------------------------------------- the Python type, wire
def test_grasps_carry_track_ids_and_ages_through_every_operation():
    positions, rotations, scores = _scene_grasps(4, seed=6)
    g = Grasps(scores, 0.05, positions, rotations, track_ids=[7, 0, 9, 3], ages=[5, 1, 2, 8])
    best = int(np.argmax(scores))
    assert g.top(1).track_ids.tolist() == [g.track_ids[best]] and g.top(1).ages.tolist() == [g.ages[best]]
    assert g[2].track_ids.tolist() == [9] and g[[3, 0]].ages.tolist() == [8, 5]
    assert g[g.track_ids > 0].track_ids.tolist() == [7, 9, 3]
    t = np.eye(4)
    t[:3, :3] = Rotation.from_euler("z", 30, degrees=True).as_matrix()
    for other in (g.transformed(t, "base"), g.flipped(), g.sorted_by_score(), Grasps.concatenate([g[:2], g[2:]])):
        assert sorted(zip(other.track_ids.tolist(), other.ages.tolist(), strict=True)) == sorted(
            zip(g.track_ids.tolist(), g.ages.tolist(), strict=True)
        )
    back = Grasps.from_dicts(g.to_dicts())
    assert back.track_ids.tolist() == [7, 0, 9, 3] and back.ages.tolist() == [5, 1, 2, 8]
    untracked = Grasps(scores, 0.05, positions, rotations)
    assert untracked.track_ids.tolist() == [0] * 4 and untracked.ages.tolist() == [0] * 4
    assert "track_id" not in untracked.to_dicts()[0]  # REST's JSON shape is unchanged


def test_track_option_and_fields_survive_the_wire_codecs():
    rgb = np.zeros((8, 8, 3), np.uint8)
    depth = np.full((8, 8), 500, np.uint16)
    payload = build_payload(rgb, depth, {"fx": 10, "fy": 10, "cx": 4, "cy": 4}, track=True, top_k=5)
    decoded = decode_request(encode_request(payload))
    assert decoded.header.options.HasField("track") and decoded.header.options.track
    assert bytes(decoded.depth) == depth.tobytes()
    untracked = decode_request(encode_request(build_payload(rgb, depth, {"fx": 10, "fy": 10, "cx": 4, "cy": 4})))
    assert not untracked.header.options.HasField("track")
    positions, rotations, scores = _scene_grasps(3, seed=7)
    g = Grasps(scores, 0.05, positions, rotations, track_ids=[2**40, 0, 5], ages=[3, 0, 1])
    message = pb.DetectResponse(grasps=grasps_to_proto(g))
    back = grasps_from_proto(pb.DetectResponse.FromString(message.SerializeToString()).grasps, "camera")
    assert back.track_ids.tolist() == [2**40, 0, 5] and back.ages.tolist() == [3, 0, 1]
    # Untracked grasps put no bytes on the wire for the new fields (proto3 leaves zeros out).
    for grasp in grasps_to_proto(Grasps(scores, 0.05, positions, rotations)):
        assert {f.name for f, _ in grasp.ListFields()}.isdisjoint({"track_id", "age"})


# ------------------------------------------------------------------------ random-init session server
def _small_frames(scene, count: int, **options) -> list[Frame]:
    rgb, depth, k = scene
    return [Frame(rgb, depth, k, 0.001, request_id=f"f{i}", options={"top_k": 10, **options}) for i in range(count)]


def test_untracked_streams_and_unary_calls_are_unchanged(server: Served, scene):
    rgb, depth, k = scene
    with GraspGrpcClient(server.target) as client:
        unary = client.detect(rgb, depth, k, top_k=10)
        streamed = _lockstep(client, _small_frames(scene, 2))
        unary_track = client.detect(rgb, depth, k, top_k=10, track=True)
        tracked = _lockstep(client, _small_frames(scene, 3, track=True))
    reference = unary.grasps.as_graspnet_array()
    assert len(reference) > 0
    for result in (*streamed, unary_track):
        np.testing.assert_allclose(result.grasps.as_graspnet_array(), reference, atol=2e-6)
        assert not result.grasps.track_ids.any() and not result.grasps.ages.any()
        assert "track" not in result.timings and "track" not in result.options
    assert not unary.warnings and not streamed[0].warnings
    assert any("DetectStream" in w for w in unary_track.warnings)
    # The same frames tracked: ids from the second frame, the filter's timing reported, same grasp count.
    assert tracked[0].options["track"] is True and "track" in tracked[0].timings
    assert not tracked[0].grasps.track_ids.any() and np.all(tracked[0].grasps.ages == 1)
    assert np.all(tracked[2].grasps.track_ids > 0) and np.all(tracked[2].grasps.ages == 3)
    assert len(tracked[2].grasps) == len(reference)
    # REST is one frame per call: the option is refused, naming the field.
    with GraspClient(server.url) as rest, pytest.raises(InvalidRequest) as err:
        rest.detect(rgb, depth, k, top_k=10, track=True)
    assert err.value.field == "options.track"
    spec = httpx.get(f"{server.url}/openapi.json").json()
    assert "DetectStream" in spec["paths"]["/v1/grasps"]["post"]["description"]


def test_streams_that_end_or_are_cancelled_free_their_tracker(server: Served, scene):
    assert _wait_for(lambda: server.metric("e3grasp_tracked_streams") == 0)
    frames = _small_frames(scene, 2, track=True)
    gate: queue.Queue[None] = queue.Queue()

    def requests() -> Iterator[Frame]:
        yield frames[0]
        gate.get(timeout=60)
        yield frames[1]

    with GraspGrpcClient(server.target) as client:
        stream = client.stream(requests())
        assert next(stream).ok
        assert server.metric("e3grasp_tracked_streams") == 1
        assert 0 < server.metric("e3grasp_tracker_bytes") <= GraspTracker.max_nbytes()
        gate.put(None)
        assert next(stream).ok
        assert list(stream) == []  # the client ended the stream
    assert _wait_for(lambda: server.metric("e3grasp_tracked_streams") == 0)
    assert server.metric("e3grasp_tracker_bytes") == 0


def test_200_concurrent_tracked_streams_stay_bounded_and_are_freed(server: Served):
    """200 tracked streams open at once on the real server (one tiny frame each; frames the queue cannot
    take come back as per-frame RESOURCE_EXHAUSTED, the stream stays open and keeps its tracker); then
    half end, half are cancelled by the client, and every tracker is released."""
    rgb = np.full((48, 64, 3), 120, np.uint8)
    depth = np.full((48, 64), 600, np.uint16)
    depth[16:32, 20:44] = 560
    k = {"fx": 60.0, "fy": 60.0, "cx": 31.5, "cy": 23.5}
    assert _wait_for(lambda: server.metric("e3grasp_tracked_streams") == 0)

    async def run() -> tuple[float, float, list[str]]:
        async with grpc.aio.insecure_channel(server.target) as channel:
            method = channel.stream_stream(
                STREAM_METHOD, request_serializer=encode_request, response_deserializer=pb.DetectResponse.FromString
            )
            calls = [method() for _ in range(200)]

            async def first(i: int, call) -> str:
                await call.write(build_payload(rgb, depth, k, request_id=f"s{i}", track=True, top_k=5))
                reply = await call.read()
                return result_from_proto(reply).error.__class__.__name__ if reply.HasField("error") else "ok"

            outcomes = await asyncio.gather(*(first(i, c) for i, c in enumerate(calls)))
            streams = await asyncio.to_thread(server.metric, "e3grasp_tracked_streams")
            held = await asyncio.to_thread(server.metric, "e3grasp_tracker_bytes")
            for call in calls[:100]:
                await call.done_writing()
            for call in calls[100:]:
                call.cancel()
            for call in calls[:100]:
                assert await call.read() == grpc.aio.EOF
            return streams, held, outcomes

    streams, held, outcomes = asyncio.run(run())
    assert streams == 200
    assert held <= 200 * GraspTracker.max_nbytes()
    assert set(outcomes) <= {"ok", "Overloaded"} and "ok" in outcomes
    assert _wait_for(lambda: server.metric("e3grasp_tracked_streams") == 0)
    assert server.metric("e3grasp_tracker_bytes") == 0


# --------------------------------------------------------------------------- trained-weights server
@pytest.fixture(scope="module")
def trained_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Served]:
    """``e3grasp serve`` with the bundled weights (320x180 network), one frame per batch, no delay."""
    log_path = tmp_path_factory.mktemp("serve_trained") / "trained.log"
    http_port, grpc_port = free_port(), free_port()
    cmd = [sys.executable, "-m", "e3grasp.cli", "serve", "--host", "127.0.0.1", "--http-port", str(http_port)]
    cmd += ["--grpc-port", str(grpc_port), "--num-threads", "1", "--max-batch-size", "1", "--max-delay-ms", "0"]
    log = log_path.open("w")
    served = Served(subprocess.Popen(cmd, cwd=REPO, stdout=log, stderr=subprocess.STDOUT), http_port, grpc_port, log)
    try:
        yield served.wait_ready()
    finally:
        served.stop()


def _render_orbit(
    tmp_path: Path, views: int = 20, step_deg: float = 1.0
) -> tuple[list[tuple[np.ndarray, np.ndarray, np.ndarray]], dict[str, float]]:
    """A box, a can and a bar on a table, seen from a camera orbiting it (elevation 55°, 0.5 m, ``step_deg``
    of azimuth per view) at 320x180: (rgb, depth uint16 mm, camera→base pose) per view."""
    pytest.importorskip("pybullet")
    trimesh = pytest.importorskip("trimesh")
    from training.synth.camera import look_at, realsense_intrinsics
    from training.synth.objects import ObjectLibrary
    from training.synth.scene import TabletopScene

    meshes = {
        "box": trimesh.creation.box((0.06, 0.08, 0.05)),
        "can": trimesh.creation.cylinder(0.033, 0.10, sections=48),
        "bar": trimesh.creation.box((0.04, 0.04, 0.12)),
    }
    entries = []
    for i, (name, mesh) in enumerate(meshes.items()):
        mesh.export(tmp_path / f"{name}.stl")
        entries.append({"id": i, "name": name, "source": "file", "file": f"{name}.stl", "scale": 1.0, "split": "seen"})
    (tmp_path / "objects.json").write_text(json.dumps({"objects": entries}))
    library = ObjectLibrary(tmp_path / "cache", tmp_path / "objects.json")
    k = realsense_intrinsics(320, 180)
    out = []
    with TabletopScene(library) as scene:
        placements = ((-0.07, 0.02, 0.025, 0.3), (0.06, -0.04, 0.05, 0.0), (0.03, 0.09, 0.06, 0.8))
        colours = ((0.8, 0.2, 0.2), (0.2, 0.6, 0.3), (0.2, 0.3, 0.8))
        for i, ((x, y, z, yaw), colour) in enumerate(zip(placements, colours, strict=True)):
            pose = np.eye(4)
            pose[:3, :3] = Rotation.from_euler("z", yaw).as_matrix()
            pose[:3, 3] = (x, y, z)
            scene.add_object(i, pose, colour, mass=0.0)
        for v in range(views):
            azimuth, elevation = np.deg2rad(20 + step_deg * v), np.deg2rad(55)
            eye = 0.5 * np.array(
                [np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)]
            )
            camera = look_at(eye, [0.0, 0.0, 0.03])
            view = scene.render(camera, k, 320, 180, light_dir=[0.4, -0.3, 1.0])
            out.append((view.rgb, np.round(view.depth_m * 1000).astype(np.uint16), camera))
    return out, {"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy}


def test_rendered_moving_camera_sequence_keeps_ids_in_the_base_frame(
    trained_server: Served, tmp_path, record_testsuite_property
):
    views, k = _render_orbit(tmp_path)
    frames = [
        Frame(rgb, depth, k, 0.001, request_id=f"v{i}", options={"top_k": 50, "track": True, "extrinsics": pose,
              "base_frame_id": "base"})
        for i, (rgb, depth, pose) in enumerate(views)
    ]  # fmt: skip
    with GraspGrpcClient(trained_server.target, timeout_s=120) as client:
        results = _lockstep(client, frames)
    base = [r.grasps_base for r in results]
    assert all(b is not None and b.frame_id == "base" and len(b) >= 5 for b in base)
    # The camera-frame grasps are the tracked base-frame ones seen through the inverse extrinsics.
    for result, (_, _, pose) in zip(results, views, strict=True):
        np.testing.assert_array_equal(result.grasps.track_ids, result.grasps_base.track_ids)
        expected = result.grasps_base.transformed(np.linalg.inv(pose), "camera")
        np.testing.assert_allclose(result.grasps.translations, expected.translations, atol=1e-6)
    persistence = _persistence(base)
    # The top grasp's track (the id that led most frames): its base-frame position over the whole run.
    leaders = [int(b.track_ids[0]) for b in base if b.track_ids[0]]
    leader = max(set(leaders), key=leaders.count)
    path = np.array([b.translations[b.track_ids == leader][0] for b in base if (b.track_ids == leader).any()])
    drift = float(np.linalg.norm(path - path[0], axis=1).max())
    # The camera itself moved: the same grasp's camera-frame position changed by a few centimetres.
    camera_path = np.array([r.grasps.translations[r.grasps.track_ids == leader][0] for r in results
                            if (r.grasps.track_ids == leader).any()])  # fmt: skip
    camera_motion = float(np.linalg.norm(camera_path - camera_path[0], axis=1).max())
    record_testsuite_property("rendered_top5_id_persistence", round(persistence, 3))
    record_testsuite_property("rendered_top_track_frames", len(path))
    record_testsuite_property("rendered_top_track_max_drift_mm", round(drift * 1000, 2))
    record_testsuite_property("rendered_top_track_camera_motion_mm", round(camera_motion * 1000, 1))
    assert persistence >= 0.90, persistence
    assert len(path) >= 15, len(path)
    assert drift <= 0.005, drift
    assert camera_motion >= 0.010, camera_motion  # 2x the base-frame bound: tracking the camera frame would fail


def _noisy_sample_frames(count: int, sigma_units: float, seed: int, **options) -> list[Frame]:
    rgb = cv2.cvtColor(cv2.imread(str(SAMPLE / "rgb.png")), cv2.COLOR_BGR2RGB)
    depth = cv2.imread(str(SAMPLE / "depth.png"), cv2.IMREAD_UNCHANGED)
    meta = json.loads((SAMPLE / "intrinsics.json").read_text())
    k = {key: meta[key] for key in ("fx", "fy", "cx", "cy")}
    rng = np.random.default_rng(seed)
    frames = []
    for i in range(count):
        noisy = np.clip(np.round(depth + rng.normal(0.0, sigma_units, depth.shape)), 1, 65535)
        noisy = np.where(depth > 0, noisy, 0).astype(np.uint16)
        frames.append(Frame(rgb, noisy, k, meta["depth_scale"], request_id=f"n{i}", options={"top_k": 50, **options}))
    return frames


def test_sample_frame_with_fresh_depth_noise_keeps_ids_and_steadies_the_top_grasp(
    trained_server: Served, record_testsuite_property
):
    with GraspGrpcClient(trained_server.target, timeout_s=120) as client:
        tracked = [r.grasps for r in _lockstep(client, _noisy_sample_frames(12, 1.5, seed=0, track=True))]
        untracked = [r.grasps for r in _lockstep(client, _noisy_sample_frames(12, 1.5, seed=0))]
    assert all(len(g) >= 5 for g in tracked)
    persistence = _persistence(tracked)
    # Frames 5-12 (1-based): position of whatever each stream returns first.
    tracked_jitter = _jitter_m(np.array([g.translations[0] for g in tracked[4:12]]))
    untracked_jitter = _jitter_m(np.array([g.translations[0] for g in untracked[4:12]]))
    record_testsuite_property("noise_top5_id_persistence", round(persistence, 3))
    record_testsuite_property("noise_top_jitter_tracked_mm", round(tracked_jitter * 1000, 3))
    record_testsuite_property("noise_top_jitter_untracked_mm", round(untracked_jitter * 1000, 3))
    assert persistence >= 0.80, persistence
    assert untracked_jitter > 0
    assert tracked_jitter <= untracked_jitter / 3, (tracked_jitter, untracked_jitter)
    assert len({int(g.track_ids[0]) for g in tracked[4:12]}) == 1  # one top grasp over frames 5-12


def test_camera_stream_example_prints_the_tracked_top_grasp(trained_server: Served):
    example = REPO / "clients" / "python" / "examples" / "camera_stream.py"
    cmd = [sys.executable, str(example), "--target", trained_server.target, "--frames", str(SAMPLE), "--loop"]
    cmd += ["--max-frames", "5", "--fps", "3", "--track"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stderr[-3000:]
    lines = [json.loads(line) for line in done.stdout.splitlines()]
    results, summary = lines[:-1], lines[-1]["summary"]
    assert summary["failed"] == 0 and len(results) >= 3
    tops = [line["top"] for line in results]
    assert tops[0]["track_id"] == 0 and tops[0]["age"] == 1  # first sight: tentative
    later = {top["track_id"] for top in tops[1:]}
    assert len(later) == 1 and later.pop() > 0  # the same, confirmed id on every later frame
    assert all(len(top["position"]) == 3 and len(top["quaternion"]) == 4 for top in tops)
    assert [top["age"] for top in tops] == sorted(top["age"] for top in tops)
