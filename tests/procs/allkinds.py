"""A test process writing every dtype, shape and kind with values a test can predict."""

from __future__ import annotations

import numpy as np

from dsim import Process, Var


def expected(k: int) -> dict:
    """The values written at step k (k = 1, 2, ...)."""
    return {
        "rt.f64": k * 0.5,
        "rt.f64_arr": np.arange(6.0).reshape(2, 3) * k,
        "rt.i64": -k,
        "rt.i64_arr": np.array([k, 2 * k, 3 * k, 2**40]),
        "rt.flag": k % 2 == 0,
        "rt.flags": np.array([k % 2 == 0, True, False]),
        "rt.text": f"step {k} ü",
        "rt.raw": bytes([k % 256, 0, 255]),
        "rt.inf": float("inf") if k % 3 == 0 else -1.0,
    }


class AllKinds(Process):
    rate = 1000.0
    params = {"samples": 500}
    outputs = (
        Var("rt.f64", unit="m"), Var("rt.f64_arr", shape=(2, 3), unit="mm"),
        Var("rt.i64", "int64"), Var("rt.i64_arr", "int64", shape=(4,)),
        Var("rt.flag", "bool"), Var("rt.flags", "bool", shape=(3,)),
        Var("rt.text", "str"), Var("rt.raw", "bytes"), Var("rt.inf", nonfinite=True),
        Var("rt.stream", shape=(3,), kind="stream", unit="N"),
        Var("rt.model", "bytes", kind="blob"),
        Var("rt.count", "int64", settable=True, limits=(0, 100)),
    )

    def setup(self):
        self.k = 0
        self.write("rt.count", 0)

    def step(self):
        if self.k >= self.p["samples"]:
            return
        self.k += 1
        self.bus.write_many(expected(self.k))
        self.write("rt.stream", np.array([self.k, -self.k, 0.25 * self.k]))
        if self.k in (1, self.p["samples"] // 2, self.p["samples"]):
            self.write("rt.model", bytes(range(256)) * (self.k % 7 + 1))


PROCESS = AllKinds
