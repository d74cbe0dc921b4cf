"""Backend configs are typed and chosen by their `type` key; a bad one is a one-line error naming the problem."""

from __future__ import annotations

import pytest

from drivers.backends.configs import MockConfig, NextageConfig, make_backend, parse_backend_config
from drivers.backends.mock import MockBackend
from drivers.backends.nextage import NextageBackend
from drivers.bridge import backend_config, build_parser
from drivers.errors import DriverError


def test_the_type_key_chooses_the_config_class():
    assert isinstance(parse_backend_config({"type": "mock", "time_factor": 5.0}), MockConfig)
    assert parse_backend_config({"type": "nextage", "url": "nxo:15005"}) == NextageConfig(url="nxo:15005")


@pytest.mark.parametrize("data,words", [
    ({"type": "robot"}, "backend type 'robot' is unknown; valid: mock, sim, nextage"),
    ({"time_factor": 1.0}, "backend type None is unknown"),
    ({"type": "sim"}, "sim backend config: sim_world: Field required"),
    ({"type": "mock", "time_factor": 0}, "mock backend config: time_factor: Input should be greater than 0"),
    ({"type": "mock", "lag": 0.1}, "mock backend config: lag: Extra inputs are not permitted"),
    ({"type": "mock", "time_factor": float("inf")}, "mock backend config: time_factor: Input should be a finite"),
    ({"type": "sim", "sim_world": "w.json", "initial_q": [0.0, float("nan")]}, "initial_q.1: Input should be a finite"),
    ({"type": "mock", "lag\nX": 0.1}, "mock backend config: 'lag\\nX': Extra inputs are not permitted"),
])
def test_a_bad_config_names_what_is_wrong(data, words):
    with pytest.raises(DriverError) as err:
        parse_backend_config(data)
    assert words in str(err.value) and "\n" not in str(err.value)


def test_the_bridge_command_line_becomes_a_typed_config(limits, limits_file):
    a = build_parser().parse_args(["--cell-id", "c", "--listen", "tcp/127.0.0.1:1", "--limits", str(limits_file),
                                   "--time-factor", "4", "--gripper-time", "0.3", "--gripper-open-time", "0.1"])
    config = backend_config(a, limits)
    assert config == MockConfig(time_factor=4.0, gripper_open_s=0.1, gripper_close_s=0.3)
    backend = make_backend(config, limits)
    assert isinstance(backend, MockBackend) and backend.time_factor == 4.0
    nxo = make_backend(NextageConfig(gripper_close_s=0.7), limits)
    assert isinstance(nxo, NextageBackend) and nxo.gripper_close_s == 0.7
