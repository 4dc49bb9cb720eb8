"""A test process that writes, as JSON lines to `path`, each change of the variables it watches and of
the liveliness of the session's processes, with the time it saw them: the observer of a multi-host test,
inside the test's network namespace."""

import json
import time

from dsim import Process


class Watcher(Process):
    rate = 200.0
    inputs = ("servos.safe", "table.safe")
    params = {"path": "", "watch": ["servos.safe", "table.safe"]}

    def setup(self):
        self.out = open(self.p["path"], "a", buffering=1)
        self.last: dict = {}

    def step(self):
        now = time.time_ns()
        seen = {name: self.value(name) for name in self.p["watch"]}
        seen.update({f"alive.{n}": p.alive for n, p in self.bus.peers().items()})
        for key, value in seen.items():
            if self.last.get(key, ()) != value:
                self.last[key] = value
                self.out.write(json.dumps({"t_ns": now, "key": key, "value": value}) + "\n")

    def teardown(self):
        self.out.close()


PROCESS = Watcher
