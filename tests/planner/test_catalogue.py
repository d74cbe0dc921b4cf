"""Issue 12: every pair of the parts catalogue (scripts/make_catalogue.py) gets its expected outcome, and every
solved plan passes the independent checker on the timed trajectory at the control rate."""

from __future__ import annotations

import sys

import pytest

from tests.conftest import REPO

sys.path.insert(0, str(REPO / "scripts"))
from make_catalogue import cases, write_catalogue  # noqa: E402

NAMES = [c.name for c in cases()]


@pytest.fixture(scope="module")
def catalogue(tmp_path_factory):
    return {c.name: c for c in write_catalogue(tmp_path_factory.mktemp("catalogue"))}


def test_catalogue_has_the_listed_kinds_of_pairs():
    assert len(NAMES) >= 12
    expected = {c.name: c.expect for c in cases()}
    assert sum(v == "solved" for v in expected.values()) >= 12
    assert {"too_wide", "out_of_reach", "no_regrasp_spot"} <= {k for k, v in expected.items() if v == "infeasible"}


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_catalogue_case(catalogue, name):
    from cell.build import Cell
    from cell.planning import plan_cell, time_and_check, timing_caps
    from tests.planner.plan_checker import PlanChecker

    case = catalogue[name]
    cell = Cell.load(case.cell)
    plan = plan_cell(cell)
    assert plan.status.value == case.expect, f"{name}: {plan.status.value}: {plan.reason}"
    if case.expect == "infeasible":
        assert case.blocker in plan.reason, plan.reason
        assert plan.blocker is not None and plan.blocker["part"] in cell.part_names
        return
    assert sum(p.regrasps for p in plan.parts.values()) >= case.min_regrasps, plan.reason
    timed, _ = time_and_check(cell, plan)
    caps = timing_caps(cell)
    checker = PlanChecker(cell.robot, cell.world, tuple(cell.part_names), cell.relative_pose())
    report = checker.check_timed(plan, timed, caps.velocity_rad_s, caps.acceleration_rad_s2, caps.control_rate_hz)
    assert report.ok, f"{name}: {report}"
    assert report.grasps_closed == sum(len(p.grasp_ids) for p in plan.parts.values())
    assert report.max_penetration_m <= cell.world.contact_tolerance_m + 1e-6
