"""Run logs and saved plans carry the project version, the effective cell config and the planner options."""

from __future__ import annotations

from importlib import metadata
from pathlib import Path

import yaml

from cell.build import Cell
from cell.demo import write_demo_cell
from cell.provenance import PROVENANCE_TOPIC, plan_provenance, save_plan
from cell.runlog import RunLog, read_runlog
from cell.workflow import run_cell
from planner.plan import PlanResult

DEMO_PLAN = Path(__file__).resolve().parents[1] / "data" / "demo_plan.json"


def _cell_without_planning_keys(tmp_path) -> Cell:
    """The demo cell with its `planning` section removed: every planning value is then a default."""
    path = write_demo_cell(tmp_path)
    doc = yaml.safe_load(path.read_text())
    doc.pop("planning", None)
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return Cell.load(path)


def test_a_saved_plan_carries_its_provenance_and_still_loads(tmp_path):
    cell = _cell_without_planning_keys(tmp_path)
    plan = PlanResult.load(DEMO_PLAN)
    out = save_plan(plan, tmp_path / "plan.json", cell, time_limit_s=7.0)
    assert PlanResult.load(out).to_dict() == plan.to_dict()
    prov = plan_provenance(out)
    assert prov["version"] == metadata.version("assembly-cell")
    assert prov["cell_file"] == str(cell.path)
    # the effective config: defaults of the section the file left out are written out
    assert prov["cell_config"]["planning"]["seed"] == cell.config.planning.seed
    assert prov["planner_options"]["time_limit_s"] == 7.0
    assert prov["planner_options"]["seed"] == cell.config.planning.seed


def test_every_run_log_starts_with_the_provenance(tmp_path):
    cell = Cell.load(write_demo_cell(tmp_path))
    bad_plan = tmp_path / "not_a_plan.json"
    bad_plan.write_text("{}")
    with RunLog(tmp_path / "run.mcap") as log:
        outcome = run_cell(cell, None, runlog=log, plan_file=bad_plan, dry_run=True)
    assert outcome.status == "refused"
    prov = read_runlog(tmp_path / "run.mcap").last(PROVENANCE_TOPIC)
    assert prov["version"] == metadata.version("assembly-cell")
    assert prov["cell_config"]["cell_id"] == cell.config.cell_id
    assert prov["planner_options"]["time_limit_s"] == cell.config.planning.time_limit_s


def test_replay_names_the_version_that_wrote_the_log(tmp_path):
    from cell.replay import format_story, replay_story

    cell = Cell.load(write_demo_cell(tmp_path))
    (tmp_path / "bad.json").write_text("{}")
    with RunLog(tmp_path / "run.mcap") as log:
        run_cell(cell, None, runlog=log, plan_file=tmp_path / "bad.json", dry_run=True)
    text = format_story(replay_story(tmp_path / "run.mcap"))
    assert f"; assembly-cell {metadata.version('assembly-cell')})" in text.splitlines()[0]
