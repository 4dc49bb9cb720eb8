"""The recorder process: records the experiment's variables to MCAP while the session runs.

It records to `runs/recording-<pid>.mcap` and, when it stops, moves the file into the optimiser's run
directory (`opt.run_dir`) as `recording.mcap`, so a run's record, report and raw data stay together.
The set is what a later analysis needs: every balance sample, the table angle and its settled flag, the
measured shape, the servo commands and the controller's status, the tunnel, the trainer's figures and
all of the optimiser's variables. Not the cameras' centroids, the turntable's internals or the servo
angles: at 250 and 200 Hz those would double the recorder's load (~1.5 k messages/s here).
`dsim record` records any other set by hand.
"""

from __future__ import annotations

import os
from pathlib import Path

from dsim import Process
from dsim.recording import record


class Recorder(Process):
    rate = None
    inputs = ("opt.*", "trainer.rmse", "trainer.trained_on", "trainer.figures", "table.psi", "table.target",
              "table.settled", "balance.F", "tunnel.*", "vision.z", "control.theta_cmd", "control.status",
              "control.settled")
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
