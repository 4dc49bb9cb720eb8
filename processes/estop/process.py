"""The e-stop process: owns `estop.active` and confirms it every few tens of ms.

`dsim set estop.active true` (or any process's `request_set`) brings the servos and the turntable to
their safe state until it is set false again. The actuators also stop when this process, once heard,
falls silent: a lost e-stop stops the rig. With `latch_file`, a pressed e-stop stays pressed across a
restart of this process. Its one driver, `sim`, is the software switch alone; a hardware button would
be another driver.
"""

from __future__ import annotations

from pathlib import Path

from dsim import Process, Var, journal


class EStop(Process):
    rate = 50.0  # confirms from its own loop: a hung e-stop falls silent and stops the rig
    outputs = (Var("estop.active", "bool", settable=True,
                   description="true: every actuator holds (servos) or stops (turntable) until set false"),)
    commands = ("estop.active",)
    params = {"active": False, "latch_file": ""}  # at start-up, unless latch_file says it was pressed

    @classmethod
    def check_params(cls, p):
        if not isinstance(p["active"], bool):
            raise ValueError(f"active = {p['active']!r} must be true or false")
        if not isinstance(p["latch_file"], str):
            raise ValueError(f"latch_file = {p['latch_file']!r} must be a path (or '' for none)")

    def setup(self):
        self.latch = Path(self.p["latch_file"]) if self.p["latch_file"] else None
        active = self.p["active"]
        if self.latch is not None and self.latch.is_file():
            try:
                active = active or bool(journal.load(self.latch)["active"])
            except (ValueError, KeyError, TypeError) as exc:  # unreadable: stay on the safe side
                self.last_error, active = f"{self.latch}: {exc}: e-stop pressed", True
        self.write("estop.active", active)
        self.saved = None
        self._save(active)

    def step(self):
        self._save(self.value("estop.active"))

    def _save(self, active: bool) -> None:
        """Keep the latch file in step with the variable (atomically: journal.dump)."""
        if self.latch is None or active == self.saved:
            return
        self.latch.parent.mkdir(parents=True, exist_ok=True)
        journal.dump(self.latch, {"active": bool(active)})
        self.saved = active
