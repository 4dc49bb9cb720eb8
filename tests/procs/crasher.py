"""A test process that crashes in a step, to exercise the restart policy and the last health report.

With `wait_for` set to a variable name it crashes only once that variable has a value, so a watcher
can first make sure it sees the crasher (no race with discovery)."""

from dsim import Process, Var


class Crasher(Process):
    rate = 100.0
    inputs = ("watcher.*",)
    params = {"wait_for": ""}
    outputs = (Var("crash.n", "int64"),)

    def step(self):
        if not self.p["wait_for"] or self.value(self.p["wait_for"]) is not None:
            raise RuntimeError("deliberate crash for the test")


PROCESS = Crasher
