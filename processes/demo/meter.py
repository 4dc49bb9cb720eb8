"""Demo job: counts the `wave.y` samples that arrive for `seconds`, prints progress, then ends the session.

It takes the stream in batches ten times a second: every sample still arrives (take() returns all of
them), and the job costs little CPU."""

from __future__ import annotations

import json
import time

import numpy as np

from dsim import Process, Var


class Meter(Process):
    rate = None
    inputs = ("wave.y", "wave.phase", "tunnel.V")
    params = {"seconds": 10.0}
    outputs = (
        Var("meter.received", "int64", unit="samples", description="wave.y samples received"),
        Var("meter.progress", unit="%", limits=(0.0, 100.0), description="how far the job is"),
    )

    def run(self):
        seqs = []
        start = time.monotonic()
        report = start
        while self.running and (elapsed := time.monotonic() - start) < self.p["seconds"]:
            if not self.sleep(0.1):
                break
            seqs += [s.seq for s in self.take("wave.y")]
            self.write("meter.received", len(seqs))
            self.write("meter.progress", min(100.0, 100.0 * elapsed / self.p["seconds"]))
            self.bus.end_step()
            if time.monotonic() - report >= 1.0:
                report = time.monotonic()
                v = self.value("tunnel.V")
                print(f"meter: {elapsed:4.1f}/{self.p['seconds']:.0f} s, {len(seqs)} samples of wave.y, "
                      f"tunnel.V {v if v is None else round(v, 2)} m/s", flush=True)
        gaps = int(np.sum(np.diff(seqs) - 1)) if len(seqs) > 1 else 0
        p50, p99 = self.bus.rx.latency_us()  # frame transit of the last few thousand frames
        print("meter: summary " + json.dumps({
            "samples": len(seqs), "missing_in_sequence": gaps, "rate_hz": round(len(seqs) / self.p["seconds"], 1),
            "transit_p50_us": round(p50, 1), "transit_p99_us": round(p99, 1)}), flush=True)


PROCESS = Meter
