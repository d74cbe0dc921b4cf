"""Shared fixtures: the demo robot, its collision world and the Nextage init pose, built from repo assets."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import settings

from planner.collision import CollisionWorld, TableSpec
from planner.gripper import GripperSpec
from planner.parts import load_part
from planner.robot import NEXTAGE_GO_INITIAL_DEG, RobotModel

# Property and fuzz tests draw the same examples on every run, so CI is repeatable; set HYPOTHESIS_PROFILE=explore
# (or run benchmarks/fuzz_robot_side.py) to search new ones.
settings.register_profile("repeatable", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "repeatable"))

REPO = Path(__file__).resolve().parents[1]
ASSETS = REPO / "cell" / "assets"
URDF = ASSETS / "nextage_open.urdf"
TABLE_HEIGHT_M = -0.15

# goInitial pose of the Nextage (deg), as the factory firmware defines it
INIT_POSE_DEG = NEXTAGE_GO_INITIAL_DEG


@pytest.fixture(scope="session")
def robot() -> RobotModel:
    return RobotModel(URDF, GripperSpec())


@pytest.fixture(scope="session")
def q_init(robot) -> np.ndarray:
    return robot.q_from_named({k: np.deg2rad(v) for k, v in INIT_POSE_DEG.items()})


@pytest.fixture(scope="session")
def demo_parts():
    return {name: load_part(ASSETS / "parts" / f"{name}.stl", scale=0.001) for name in ("block", "peg")}


@pytest.fixture(scope="session")
def world(robot, demo_parts, q_init) -> CollisionWorld:
    return CollisionWorld(robot, TableSpec(TABLE_HEIGHT_M), {n: p.mesh for n, p in demo_parts.items()}, q_rest=q_init)
