"""The recorder process: records the experiment's variables to MCAP while the session runs.

It records into the optimiser's run directory (`opt.run_dir`), so a run's record, report and raw data
stay together: as `recording.mcap`, and a recorder restarted after a crash as `recording-2.mcap` and so
on (a killed recorder's part stays readable up to its last finished chunk, dsim/recording.py). When no
run directory is known within `wait_run_s` of the start, it records to `runs/recording-<pid>.mcap`
and moves that into the run directory when it stops, if there is one by then.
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


def part(run_dir: Path) -> Path:
    """The run's next recording file: recording.mcap, else recording-2.mcap, -3, ..."""
    path, k = run_dir / "recording.mcap", 1
    while path.exists():
        k += 1
        path = run_dir / f"recording-{k}.mcap"
    return path


class Recorder(Process):
    rate = None
    nice = 10  # below the timed loops of the rig (dsim.runtime.Process.nice)
    inputs = ("opt.*", "trainer.rmse", "trainer.trained_on", "trainer.figures", "table.psi", "table.target",
              "table.settled", "balance.F", "tunnel.*", "vision.z", "control.theta_cmd", "control.status",
              "control.settled")
    params = {"runs_dir": "runs", "wait_run_s": 5.0}

    @classmethod
    def check_params(cls, p):
        if not (isinstance(p["wait_run_s"], (int, float)) and p["wait_run_s"] >= 0):
            raise ValueError(f"wait_run_s = {p['wait_run_s']!r} must be a number of seconds >= 0")

    def run(self):
        run_dir = self.wait("opt.run_dir", newer_than=0, timeout=self.p["wait_run_s"])
        if run_dir is not None and Path(run_dir.value).is_dir():
            self.path = part(Path(run_dir.value))
        else:
            Path(self.p["runs_dir"]).mkdir(parents=True, exist_ok=True)
            self.path = Path(self.p["runs_dir"]) / f"recording-{os.getpid()}.mcap"
        n = record(self.bus, str(self.path), stop=self._stop)
        run_dir = self.value("opt.run_dir")
        if self.path.parent == Path(self.p["runs_dir"]) and run_dir and Path(run_dir).is_dir():
            self.path = self.path.replace(part(Path(run_dir)))
        print(f"recorder: {n} messages in {self.path}", flush=True)


PROCESS = Recorder
