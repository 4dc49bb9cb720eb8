"""A test process that crashes in its first step, to exercise the restart policy."""

from dsim import Process, Var


class Crasher(Process):
    rate = 100.0
    outputs = (Var("crash.n", "int64"),)

    def step(self):
        raise RuntimeError("deliberate crash for the test")


PROCESS = Crasher
