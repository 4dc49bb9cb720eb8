"""The recorder process: records the experiment's variables to MCAP while the session runs.

It records to `runs/recording-<pid>.mcap` and, when it stops, moves the file into the optimiser's run
directory (`opt.run_dir`) as `recording.mcap`, so a run's record, report and raw data stay together.
The set is what a later analysis needs (the balance at 1 kHz, table, shape, control, trainer and the
optimiser's samples), not the cameras' centroids: those alone would double the recorder's load.
`dsim record` records any other set by hand.
"""

from __future__ import annotations

import os
from pathlib import Path

from dsim import Process
from dsim.recording import record


class Recorder(Process):
    rate = None
    inputs = ("opt.*", "trainer.rmse", "trainer.trained_on", "trainer.figures", "table.*", "balance.F",
              "tunnel.*", "vision.z", "vision.valid", "control.*", "servos.*")
    params = {"runs_dir": "runs"}

    def run(self):
        Path(self.p["runs_dir"]).mkdir(parents=True, exist_ok=True)
        self.path = Path(self.p["runs_dir"]) / f"recording-{os.getpid()}.mcap"
        n = record(self.bus, str(self.path), stop=self._stop)
        run_dir = self.value("opt.run_dir")
        if run_dir and Path(run_dir).is_dir():
            self.path = self.path.replace(Path(run_dir) / "recording.mcap")
        print(f"recorder: {n} messages in {self.path}", flush=True)


PROCESS = Recorder
