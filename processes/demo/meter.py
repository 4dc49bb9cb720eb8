"""Demo job: counts the `wave.y` samples that arrive for `seconds`, prints progress, then ends the session."""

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
        seqs, lat = [], []
        start = time.monotonic()
        report = start
        while self.running and (elapsed := time.monotonic() - start) < self.p["seconds"]:
            self.bus.wait_change(timeout=0.1)
            now = time.time_ns()
            for s in self.take("wave.y"):
                seqs.append(s.seq)
                lat.append((now - s.t_ns) / 1e3)
            self.write("meter.received", len(seqs))
            self.write("meter.progress", min(100.0, 100.0 * elapsed / self.p["seconds"]))
            self.bus.end_step()
            if time.monotonic() - report >= 1.0:
                report = time.monotonic()
                v = self.value("tunnel.V")
                print(f"meter: {elapsed:4.1f}/{self.p['seconds']:.0f} s, {len(seqs)} samples of wave.y, "
                      f"tunnel.V {v if v is None else round(v, 2)} m/s", flush=True)
        gaps = int(np.sum(np.diff(seqs) - 1)) if len(seqs) > 1 else 0
        print("meter: summary " + json.dumps({
            "samples": len(seqs), "missing_in_sequence": gaps,
            "age_at_take_p50_us": round(float(np.percentile(lat, 50)), 1) if lat else None,
            "age_at_take_p99_us": round(float(np.percentile(lat, 99)), 1) if lat else None}), flush=True)


PROCESS = Meter
