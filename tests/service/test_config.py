"""ServiceSettings: CLI flags over E3GRASP_* environment over defaults; bad values refused by field."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from service.config import parse_settings


def test_cli_over_env_over_defaults(monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setenv("E3GRASP_MAX_BATCH_SIZE", "6")
    monkeypatch.setenv("E3GRASP_MAX_DELAY_MS", "7.5")
    monkeypatch.setenv("E3GRASP_WARMUP", "false")
    s = parse_settings(["--max-delay-ms", "2", "--max-queue", "9", "--input-size", "320x180", "--random-init"])
    assert s.max_batch_size == 6  # from the environment
    assert s.max_delay_ms == 2.0  # the flag wins
    assert s.max_queue_size == 9 and s.input_size == (320, 180) and s.random_init and not s.warmup
    assert parse_settings([]).grpc_port == 50051
    assert parse_settings([]).regions is None and parse_settings(["--regions", "48"]).regions == 48


@pytest.mark.parametrize(
    ("argv", "field"),
    [
        (["--max-batch-size", "0"], "max_batch_size"),
        (["--input-size", "640by360"], "input_size"),
        (["--input-size", "8x8"], "input_size"),
        (["--http-port", "9000", "--grpc-port", "9000"], "grpc_port"),
        (["--device", "tpu"], "device"),
        (["--max-delay-ms", "-1"], "max_delay_ms"),
        (["--regions", "0"], "regions"),
        (["--regions", "5000"], "regions"),
    ],
)
def test_bad_values_are_refused_naming_the_field(argv, field):
    with pytest.raises(ValidationError) as info:
        parse_settings(argv)
    assert field in str(info.value)
