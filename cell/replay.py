"""`cell replay LOG`: the story of a run from its MCAP run log (stages with times, plan, execution, the end)."""

from __future__ import annotations

import time
from pathlib import Path

from cell.runlog import (
    ANNOTATIONS_TOPIC, GRIPPER_TOPIC, IMAGE_TOPIC, TF_TOPIC, JOINT_STATES_TOPIC, TRAJECTORY_REPLY_TOPIC,
    TRAJECTORY_TOPIC, LogLevel, RunLogContents, PROVENANCE_TOPIC, read_runlog,
)

FINISH_STAGES = ("done", "abort")


def replay_story(path: str | Path) -> list[dict]:
    """The run as a list of story lines: `{t_s, stage, level, message, data}` relative to the first message,
    then one closing line `{stage: "end", ...}` saying whether it finished, where it stopped and why."""
    log = read_runlog(path)
    t0 = log.start_ns or 0
    story = [{"t_s": (e.stamp_ns - t0) * 1e-9, "stage": e.stage, "level": e.level.name.lower(),
              "message": e.message, "data": e.data} for e in log.events]
    story.append(_ending(log, t0))
    return story


def _ending(log: RunLogContents, t0: int) -> dict:
    """Where the run stopped and why: the finish event, the first error, or the last event before a crash."""
    planned = _planned_steps(log.last_plan)
    executed = _executed(log)
    summary = {"start_ns": log.start_ns, "path": str(log.path), "planned_steps": planned, **executed,
               "topics": dict(log.topics), "complete_file": log.complete, "reading_stopped_at": log.truncation,
               "stages": log.stages}
    prov = log.last(PROVENANCE_TOPIC)
    summary["version"] = prov.get("version") if isinstance(prov, dict) else None    # None: an older log
    errors = [e for e in log.events if e.level >= LogLevel.ERROR]
    finish = next((e for e in reversed(log.events) if e.stage in FINISH_STAGES), None)
    if finish is not None and finish.stage == "done" and not errors:
        outcome, reason, at = "finished", finish.message, finish
    elif errors:
        outcome, reason, at = "stopped", errors[0].message, errors[0]
    elif finish is not None:
        outcome, reason, at = "stopped", finish.message, finish
    else:
        at = log.events[-1] if log.events else None
        outcome = "cut off"
        reason = ("the log ends without a finish event (the writing process died)" +
                  (f"; reading stopped at: {log.truncation}" if log.truncation else ""))
    end_t = ((at.stamp_ns if at else (log.end_ns or t0)) - t0) * 1e-9
    return {"t_s": end_t, "stage": "end", "level": "error" if outcome != "finished" else "info",
            "message": f"{outcome} in stage {at.stage if at else '(none)'}: {reason}", "data": summary}


def _planned_steps(plan) -> int | None:
    """Executor steps of the plan document: its timed trajectories plus gripper events (None if it is not timed)."""
    timed = plan.get("timed") if isinstance(plan, dict) else None
    if not isinstance(timed, dict) or not isinstance(timed.get("motions"), list):
        return None
    events = timed.get("gripper_events")
    return len(timed["motions"]) + (len(events) if isinstance(events, list) else 0)


def _executed(log: RunLogContents) -> dict:
    replies = [obj for _, obj in log.documents.get(TRAJECTORY_REPLY_TOPIC, [])]
    kinds = [r.get("kind") or r.get("status") for r in replies if isinstance(r, dict)]
    return {"trajectories_sent": len(log.documents.get(TRAJECTORY_TOPIC, [])),
            "trajectory_replies": {k: kinds.count(k) for k in dict.fromkeys(kinds)},
            "gripper_events": len(log.documents.get(GRIPPER_TOPIC, [])),
            "joint_states": log.topics.get(JOINT_STATES_TOPIC, 0)}


def format_story(story: list[dict]) -> str:
    """Human-readable story: one line per event (`+12.345 s  stage  message`), then the ending and counts."""
    end = story[-1]
    start = end["data"]["start_ns"]
    when = "empty log" if start is None else time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime(start * 1e-9))
    made_by = f"; assembly-cell {end['data']['version']}" if end["data"].get("version") else ""
    lines = [f"run log {end['data']['path']} ({when}{made_by})"]
    for line in story[:-1]:
        mark = {"warning": "!", "error": "X", "fatal": "X"}.get(line["level"], " ")
        lines.append(f"{mark} +{line['t_s']:8.3f} s  {line['stage']:<10} {line['message']}")
    d = end["data"]
    lines.append("")
    lines.append(f"{'OK' if end['level'] == 'info' else 'X'} +{end['t_s']:8.3f} s  {end['message']}")
    planned = "?" if d["planned_steps"] is None else d["planned_steps"]
    replies = ", ".join(f"{k} {v}" for k, v in d["trajectory_replies"].items()) or "none"
    lines.append(f"  planned steps {planned}; trajectories sent {d['trajectories_sent']} (replies: {replies}); "
                 f"gripper events {d['gripper_events']}; joint states {d['joint_states']}")
    topics = d["topics"]
    if topics.get(TF_TOPIC) or topics.get(IMAGE_TOPIC):
        lines.append(f"  3-D: {topics.get(TF_TOPIC, 0)} transform sets, {topics.get(IMAGE_TOPIC, 0)} camera frames "
                     f"with {topics.get(ANNOTATIONS_TOPIC, 0)} overlays; `cell view {d['path']}` "
                     "or Foxglove shows them")
    stopped_at = d.get("reading_stopped_at")
    if stopped_at and stopped_at != "no footer":
        lines.append(f"  the file is damaged: reading stopped at {stopped_at}; the story above is what came before")
    elif not d["complete_file"]:
        lines.append("  the file has no footer: it was read up to its last complete chunk")
    return "\n".join(lines)
