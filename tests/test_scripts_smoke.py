"""The asset scripts (scripts/make_*.py) run as processes into a temporary folder, never into the repo, and
regenerate the committed assets: byte for byte where the output is deterministic, to a tolerance where it is not."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from tests.smoke_run import REPO, rows, run_script, script_env

ASSETS = REPO / "cell" / "assets"
# the robot facts live beside the repo in the project's shared folder, not in the repo
FACTS = Path(os.environ.get("NEXTAGE_FACTS", REPO.parent / "shared" / "nextage" / "kinematics.yaml"))

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]


@pytest.fixture(scope="module")
def env(tmp_path_factory) -> dict[str, str]:
    return script_env(tmp_path_factory.mktemp("xdg"))


def assert_same_bytes(made: Path, committed: Path) -> None:
    assert made.read_bytes() == committed.read_bytes(), f"{made.name} differs from the committed {committed}"


def test_make_demo_parts_regenerates_the_committed_meshes(env, tmp_path):
    out = run_script("scripts/make_demo_parts.py", "--out", str(tmp_path), env=env)
    assert len(rows(out, r"(block|peg): \d+ faces, volume [\d.]+ cm\^3, watertight True$")) == 2, out
    for name in ("block", "peg"):
        assert_same_bytes(tmp_path / f"{name}.stl", ASSETS / "parts" / f"{name}.stl")


def test_make_sequence_parts_regenerates_the_committed_meshes(env, tmp_path):
    out = run_script("scripts/make_sequence_parts.py", "--out", str(tmp_path), env=env)
    committed = sorted(p.relative_to(ASSETS) for d in ("parts3", "parts4") for p in (ASSETS / d).glob("*.stl"))
    assert len(rows(out, r"parts[34]/\w+: \d+ faces, volume [\d.]+ cm\^3$")) == len(committed) == 7, out
    for rel in committed:
        assert_same_bytes(tmp_path / rel, ASSETS / rel)


def test_make_peg_first_regenerates_the_committed_variant(env, tmp_path):
    run_script("scripts/make_peg_first.py", "--out", str(tmp_path / "peg_first.yaml"), env=env)
    assert_same_bytes(tmp_path / "peg_first.yaml", ASSETS / "demo_cell_peg_first.yaml")


@pytest.mark.skipif(not FACTS.is_file(), reason=f"robot facts {FACTS} not here (set NEXTAGE_FACTS)")
def test_make_urdf_regenerates_the_committed_urdf(env, tmp_path):
    out = run_script("scripts/make_urdf.py", str(FACTS), "--out", str(tmp_path / "robot.urdf"), env=env)
    assert rows(out, r"wrote .*robot\.urdf \(15 joints, 16 links\)$"), out
    assert_same_bytes(tmp_path / "robot.urdf", ASSETS / "nextage_open.urdf")


def test_make_urdf_without_its_facts_file_is_a_one_line_error(env, tmp_path):
    missing = tmp_path / "kinematics.yaml"
    out = subprocess.run([sys.executable, str(REPO / "scripts/make_urdf.py"), str(missing), "--out",
                          str(tmp_path / "robot.urdf")], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 1 and out.stderr.strip() == (f"make_urdf: facts file {missing} not found; pass the path "
                                                          "of shared/nextage/kinematics.yaml")
    assert not (tmp_path / "robot.urdf").exists()


def test_make_calibration_regenerates_the_committed_calibration(env, tmp_path):
    """camera.yaml byte for byte; extrinsics.yaml carries a time stamp, so its numbers are compared (1 µm, 1e-5)."""
    out = run_script("scripts/make_calibration.py", "--out", str(tmp_path), env=env)
    assert rows(out, r"intrinsics: 30 views, RMS 0\.\d+ px"), out
    assert rows(out, r"extrinsics \(table board\): RMS 0\.\d+ px"), out
    assert_same_bytes(tmp_path / "camera.yaml", ASSETS / "calibration" / "camera.yaml")
    made = yaml.safe_load((tmp_path / "extrinsics.yaml").read_text())
    committed = yaml.safe_load((ASSETS / "calibration" / "extrinsics.yaml").read_text())
    assert made.keys() == committed.keys()
    for key in ("format", "parent_frame", "camera_frame", "method"):
        assert made[key] == committed[key], key
    for key, tol in (("xyz_m", 1e-6), ("quaternion_xyzw", 1e-5), ("rpy_rad", 1e-5)):
        np.testing.assert_allclose(made["X_WC"][key], committed["X_WC"][key], rtol=0, atol=tol, err_msg=key)
    assert made["residuals"]["n_views"] == committed["residuals"]["n_views"] == 3


def test_make_catalogue_writes_every_case_as_a_loadable_cell_file(env, tmp_path):
    out = run_script("scripts/make_catalogue.py", str(tmp_path), env=env)
    listed = rows(out, r"\w+ +(solved|infeasible) +\S+cell\.yaml$")
    assert len(listed) >= 15 and len(listed) == len(out.splitlines()), out
    for line in listed:
        name, _, cell = line.split()
        raw = yaml.safe_load(Path(cell).read_text())
        assert Path(cell).parent == tmp_path / name
        assert list(raw["parts"]) and all((Path(cell).parent / p["mesh"]).is_file() for p in raw["parts"].values())


def test_make_test_data_regenerates_the_committed_recordings(env, tmp_path):
    out = run_script("scripts/make_test_data.py", "--out", str(tmp_path), env=env)
    frames = {"teach.mcap": 24, "scene_upright.mcap": 4, "scene_regrasp.mcap": 4, "scene_no_peg.mcap": 4}
    listed = rows(out, r"\w+\.mcap: \d+ frames, [\d.]+ MB$")
    assert sorted(line.split(":")[0] for line in listed) == sorted(frames), out
    for line in listed:
        name, rest = line.split(": ")
        assert rest.startswith(f"{frames[name]} frames"), line
        assert_same_bytes(tmp_path / name, REPO / "tests" / "data" / name)
