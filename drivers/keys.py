"""Key expressions of the robot protocol, all under cell/<cell_id>/robot/ (see docs/protocol.md)."""

from __future__ import annotations

import re
from dataclasses import dataclass

from drivers.errors import DriverError

_CELL_ID = re.compile(r"^[A-Za-z0-9_\-]+$")


@dataclass(frozen=True)
class RobotKeys:
    """Key expressions for one cell's robot; cell_id is a plain token (letters, digits, '_', '-')."""

    cell_id: str

    def __post_init__(self) -> None:
        if not _CELL_ID.match(self.cell_id):
            raise DriverError(f"cell id {self.cell_id!r} is not valid; use letters, digits, '_' or '-' only")

    @property
    def root(self) -> str:
        """cell/<id>/robot"""
        return f"cell/{self.cell_id}/robot"

    @property
    def state(self) -> str:
        """Joint states published by the bridge (>= 100 Hz)."""
        return f"{self.root}/state"

    @property
    def trajectory(self) -> str:
        """Queryable: execute a timed trajectory; reply accepted or rejected."""
        return f"{self.root}/trajectory"

    @property
    def gripper(self) -> str:
        """Queryable: open/close a gripper; reply when done."""
        return f"{self.root}/gripper"

    @property
    def stop(self) -> str:
        """Queryable: safe stop of the running trajectory."""
        return f"{self.root}/stop"

    @property
    def events(self) -> str:
        """Execution events published by the bridge (accepted/progress/done/stopped/fault)."""
        return f"{self.root}/events"

    @property
    def alive(self) -> str:
        """Liveliness token of the bridge."""
        return f"{self.root}/alive"

    @property
    def fault(self) -> str:
        """Queryable, test-only: fault switches of the mock backend."""
        return f"{self.root}/fault"

    @property
    def sim_parts(self) -> str:
        """Sim only: the parts' true poses (published and queryable)."""
        return f"{self.root}/sim/parts"

    @property
    def sim_contacts(self) -> str:
        """Sim only: contact begin/end events."""
        return f"{self.root}/sim/contacts"

    def client(self, client_id: str) -> str:
        """Liveliness token a commanding client declares so the bridge can stop if it disappears."""
        if not _CELL_ID.match(client_id):
            raise DriverError(f"client id {client_id!r} is not valid; use letters, digits, '_' or '-' only")
        return f"{self.root}/clients/{client_id}"

    def is_client(self, key: str) -> bool:
        """True when key is exactly one client token under clients/ (what the bridge's subscriber sees)."""
        prefix = f"{self.root}/clients/"
        return key.startswith(prefix) and bool(_CELL_ID.match(key[len(prefix):]))

    @property
    def clients(self) -> str:
        """Wildcard over all client liveliness tokens."""
        return f"{self.root}/clients/*"
