"""A saved plan is checked for its meaning before it runs: edited or broken plan files are refused, one line each."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest

from cell.build import Cell
from cell.errors import CellError
from cell.plan_meaning import check_plan_meaning
from cell.workflow import run_cell
from planner.plan import PlanResult

REPO = Path(__file__).resolve().parents[2]
DEMO = REPO / "cell" / "assets" / "demo_cell.yaml"
pytestmark = pytest.mark.slow          # plans the demo once (~10 s)


@pytest.fixture(scope="module")
def cell() -> Cell:
    return Cell.load(DEMO)


@pytest.fixture(scope="module")
def plan_dict(cell, tmp_path_factory) -> dict:
    from cell.planning import plan_cell
    plan = plan_cell(cell)
    assert plan.solved, plan.reason
    return plan.to_dict()


def _check(cell, d: dict) -> None:
    check_plan_meaning(PlanResult.from_dict(d), cell.robot, cell.config.part_names, cell.relative_pose(),
                       cell.config.assembly.position_xy_m)


def test_the_planners_own_plan_means_what_it_says(cell, plan_dict):
    _check(cell, plan_dict)


def _first(d: dict, pred) -> int:
    return next(i for i, s in enumerate(d["segments"]) if pred(s))


def mutations(d: dict) -> dict[str, tuple[dict, str]]:
    """Broken copies of a plan and the phrase their refusal must contain."""
    out = {}
    m = copy.deepcopy(d)
    m["segments"] = []
    out["no segments"] = (m, "no segments")
    m = copy.deepcopy(d)
    m["segments"][_first(m, lambda s: s["gripper_after"] == "close")]["gripper_after"] = None
    out["close removed"] = (m, "never closed on it")
    m = copy.deepcopy(d)
    m["segments"][_first(m, lambda s: s["gripper_after"] == "open")]["gripper_after"] = None
    out["open removed"] = (m, "but does not carry it")
    m = copy.deepcopy(d)
    k = _first(m, lambda s: s["kind"] == "insert")
    m["segments"] = m["segments"][:k]
    out["stops before inserting"] = (m, "still in hand")
    m = copy.deepcopy(d)
    m["final_poses"]["peg"][0][3] += 0.01
    out["final pose edited"] = (m, "away from its final pose")
    m = copy.deepcopy(d)
    k = _first(m, lambda s: s["kind"] == "carry")
    m["segments"][k]["path"][-1][m["joint_names"].index("RARM_JOINT0")] += 0.05
    out["jump between segments"] = (m, "starts")
    m = copy.deepcopy(d)
    m["segments"][0]["path"] = [[0.0, 1.0]]
    out["wrong path shape"] = (m, "path has shape")
    m = copy.deepcopy(d)
    m["status"] = "infeasible"
    out["not solved"] = (m, "not solved")
    m = copy.deepcopy(d)
    k = _first(m, lambda s: s["held"])
    m["segments"][k]["X_GP"] = [[1, 0], [0, 1]]
    out["bad X_GP"] = (m, "4x4")
    return out


@pytest.mark.parametrize("name", ["no segments", "close removed", "open removed", "stops before inserting",
                                  "final pose edited", "jump between segments", "wrong path shape", "not solved",
                                  "bad X_GP"])
def test_a_broken_plan_is_refused_with_the_reason(cell, plan_dict, name):
    d, phrase = mutations(plan_dict)[name]
    with pytest.raises(CellError, match=phrase) as exc:
        _check(cell, d)
    assert "\n" not in str(exc.value)


def test_run_refuses_a_plan_without_its_close_before_anything_moves(cell, plan_dict, tmp_path):
    d, _ = mutations(plan_dict)["close removed"]
    path = tmp_path / "no_close.json"
    path.write_text(json.dumps(d))
    outcome = run_cell(cell, plan_file=path, dry_run=True)
    assert outcome.status == "refused" and "never closed" in outcome.message


@pytest.mark.parametrize("text", ["null", "[]", "{}", '{"schema_version": 1}', "not json"])
def test_plan_files_that_are_not_plans_are_refused_in_one_line(cell, tmp_path, text):
    path = tmp_path / "plan.json"
    path.write_text(text)
    outcome = run_cell(cell, plan_file=path, dry_run=True)
    assert outcome.status == "refused" and str(path) in outcome.message and "\n" not in outcome.message


def test_the_plan_check_applies_the_bridges_admission_rules(cell, plan_dict):
    from cell.planning import time_and_check
    _, report = time_and_check(cell, PlanResult.from_dict(plan_dict), check=True)
    assert report.ok, [str(v) for v in report.violations[:3]]             # what the bridge accepts passes
    # a bridge stricter than the planner's caps (its acceleration limit below the planning one)
    strict = Cell(cell.config.model_copy(update={"driver": cell.config.driver.model_copy(
        update={"hard_acceleration_rad_s2": 0.5})}), cell.path)
    _, report = time_and_check(strict, PlanResult.from_dict(plan_dict), check=True)
    kinds = {v.check for v in report.violations}
    assert "bridge:acceleration" in kinds, kinds
    assert all(v.check.startswith("bridge:") for v in report.violations)   # the planner's own check still passes
