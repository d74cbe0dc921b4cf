"""Ending child processes (the robot bridge, service workers) reliably: continue, terminate, then kill."""

from __future__ import annotations

import signal
import subprocess


def end_process(proc: subprocess.Popen, timeout_s: float = 5.0) -> None:
    """End `proc` if it still runs: wake it if it was stopped, SIGTERM, and SIGKILL if it ignores that."""
    if proc.poll() is not None:
        return
    proc.send_signal(signal.SIGCONT)   # a SIGSTOPped process cannot act on SIGTERM
    proc.terminate()
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=timeout_s)
