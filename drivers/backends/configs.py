"""Typed backend configs, chosen by their `type` key (`mock`, `sim`, `nextage`), and the backend each one makes."""

from __future__ import annotations

from typing import Annotated, Literal, Union

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

from drivers.backends.base import Backend
from drivers.errors import DriverError
from drivers.limits import RobotLimits
from drivers.messages import FaultMsg, schema_problems


class _Config(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class MockConfig(_Config):
    """The kinematic mock robot: sim seconds per wall second, tracking lag, hand times; parts from a sim world."""

    type: Literal["mock"] = "mock"
    time_factor: float = Field(1.0, gt=0)
    lag_tau_s: float = Field(0.0, ge=0)
    gripper_open_s: float = Field(0.5, ge=0)
    gripper_close_s: float = Field(0.5, ge=0)
    initial_q: list[float] | None = None          # rad, controller order
    sim_world: str | None = None                  # kinematic parts (sim-only keys, nudge fault) from this world file
    faults: list[FaultMsg] = Field(default_factory=list)


class SimConfig(_Config):
    """The MuJoCo cell: its world file (written by the cell); time factor 0 runs as fast as possible."""

    type: Literal["sim"] = "sim"
    sim_world: str
    time_factor: float = Field(0.0, ge=0)
    initial_q: list[float] | None = None
    faults: list[FaultMsg] = Field(default_factory=list)


class NextageConfig(_Config):
    """The real Nextage through hrpsys (NextageClient): robot name, name-server URL, assumed hand times."""

    type: Literal["nextage"] = "nextage"
    robot: str = "RobotHardware0"
    url: str = ""
    gripper_open_s: float = Field(0.5, ge=0)
    gripper_close_s: float = Field(0.5, ge=0)


BackendConfig = Annotated[Union[MockConfig, SimConfig, NextageConfig], Field(discriminator="type")]
_ADAPTER: TypeAdapter = TypeAdapter(BackendConfig)
BACKEND_TYPES = ("mock", "sim", "nextage")


def parse_backend_config(data: dict) -> MockConfig | SimConfig | NextageConfig:
    """A backend config from plain data; DriverError naming every problem and the valid types otherwise."""
    if not isinstance(data, dict) or data.get("type") not in BACKEND_TYPES:
        got = data.get("type") if isinstance(data, dict) else data
        raise DriverError(f"backend type {got!r} is unknown; valid: {', '.join(BACKEND_TYPES)}")
    try:
        return _ADAPTER.validate_python(data)
    except ValidationError as exc:
        problems = "; ".join(schema_problems(exc, skip=1))      # the path less the `type` tag
        raise DriverError(f"{data['type']} backend config: {problems}") from None


def make_backend(config: MockConfig | SimConfig | NextageConfig, limits: RobotLimits) -> Backend:
    """The (not yet opened) backend a config describes, for these limits."""
    if isinstance(config, NextageConfig):
        from drivers.backends.nextage import NextageBackend
        return NextageBackend(limits, robotname=config.robot, url=config.url, gripper_open_s=config.gripper_open_s,
                              gripper_close_s=config.gripper_close_s)
    q0 = None if config.initial_q is None else np.asarray(config.initial_q, dtype=np.float64)
    if isinstance(config, MockConfig):
        from drivers.backends.mock import MockBackend
        parts = None
        if config.sim_world:
            from drivers.backends.kinematic_parts import KinematicParts
            from drivers.backends.sim.world import SimWorld
            parts = KinematicParts(SimWorld.from_file(config.sim_world), limits.names)
        backend = MockBackend(limits, initial_q=q0, time_factor=config.time_factor, lag_tau_s=config.lag_tau_s,
                              gripper_open_s=config.gripper_open_s, gripper_close_s=config.gripper_close_s,
                              parts=parts)
    else:
        from drivers.backends.sim.backend import SimBackend
        from drivers.backends.sim.world import SimWorld
        backend = SimBackend(limits, SimWorld.from_file(config.sim_world), initial_q=q0,
                             time_factor=config.time_factor)
    for f in config.faults:
        backend.set_faults(f)
    return backend
