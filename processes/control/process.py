"""The shape control process (paper §IV-B): `opt.z_ref` and `vision.z` in, `control.theta_cmd` out, at 60 Hz.

The controller (shape.py: adaptive, feedforward or PID, chosen by `mode`) turns the reference TE shape
and the measured one into servo commands. Guards around it:
- a z_ref with any |z_i| over `z_max_mm` (the optimiser's TE limit) is refused, said in `control.status`
  and the health's last error, and never reaches the servos: the last accepted reference stays;
- when `vision.z` has not arrived for `stale_s`, no station is valid, or the servos are in their safe state
  (`servos.safe`: they would not follow, and the adaptation would learn from a wing that does not move),
  the command is held (and still confirmed, `commands`) and the status says so; stations that are
  invalid this frame are held by the controller itself;
- whatever the controller computes, the command is clamped to ±`theta_max_deg`;
- `control.settled` says when the shape has reached the reference (each station within `settle_mm`,
  or its servo at the limit) and stayed there `settle_hold_s`, or has been tracked `settle_max_s`
  (a shape the coupled skin cannot take exactly): the experiment waits for it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dsim import Process, Var
from processes.wing.geometry import N_ACTUATORS

from . import shape

MODES = ("adaptive", "pid", "feedforward")


class Control(Process):
    rate = 60.0  # paper §IV-A: the control sampling interval is 16.67 ms
    drivers = ("sim",)  # the controller is software: the same with a real rig
    inputs = ("opt.z_ref", "vision.z", "vision.valid", "servos.safe")
    commands = ("control.theta_cmd",)
    params = {
        "mode": "adaptive",
        "z_max_mm": 10.0,  # the TE limit (paper §V-C)
        "theta_max_deg": 25.0,  # the servo limit (paper §V-A)
        "stale_s": 0.1,  # vision silent this long: hold the command
        # control.settled: every station within settle_mm of the reference (or its servo at the limit,
        # where it can do no more) for settle_hold_s, or settle_max_s of live tracking (a shape the coupled
        # skin cannot take exactly: as close as it gets): what the experiment waits for before it averages
        "settle_mm": 0.3, "settle_hold_s": 0.15, "settle_max_s": 2.0,
        "g0_mm_per_deg": 0.45,  # adaptive: the prior own gain dz/dθ (26 mm linkage: 26·π/180)
        "backlash_deg": 1.0,  # adaptive: the linkage's play to invert (the servo twin's; 0: off)
        # the wind-off θ→z map (.npz of Feedforward.save: theta_grid, z_table, backlash_deg): needed by
        # feedforward; given to adaptive, its slope and loop width replace g0_mm_per_deg and backlash_deg
        "feedforward_map": "",
    }
    outputs = (
        Var("control.theta_cmd", shape=(N_ACTUATORS,), unit="deg", limits=(-25.0, 25.0),
            description="servo commands"),
        Var("control.err", shape=(N_ACTUATORS,), unit="mm", nonfinite=True,
            description="z_ref - vision.z; NaN where the station is not measured"),
        Var("control.z_ref", shape=(N_ACTUATORS,), unit="mm", description="the reference in force"),
        Var("control.mode", "str", description="the controller in use"),
        Var("control.status", "str", description="tracking, holding (and why), or the last refusal"),
        Var("control.settled", "bool", description="the shape is at the reference (or at the servo limits), "
            "and has stayed there settle_hold_s"),
    )

    @classmethod
    def check_params(cls, p):
        if p["mode"] not in MODES:
            raise ValueError(f"mode {p['mode']!r} is unknown (known: {', '.join(MODES)})")
        if p["mode"] == "feedforward" and not Path(p["feedforward_map"]).is_file():
            raise ValueError(f"mode feedforward needs feedforward_map, the wind-off θ→z map (.npz); "
                             f"{p['feedforward_map']!r} is not a file")
        if p["feedforward_map"]:
            shape.Feedforward.load(p["feedforward_map"])  # refuses a missing or malformed map at load
        if not 0 <= p["backlash_deg"] <= 5:
            raise ValueError(f"backlash_deg = {p['backlash_deg']} must be in 0..5")
        if not 0.05 <= p["g0_mm_per_deg"] <= 5:
            raise ValueError(f"g0_mm_per_deg = {p['g0_mm_per_deg']} must be in 0.05..5")
        if not 0 < p["z_max_mm"] <= 20:
            raise ValueError(f"z_max_mm = {p['z_max_mm']} must be in (0, 20]")
        if not 0 < p["theta_max_deg"] <= 25:
            raise ValueError(f"theta_max_deg = {p['theta_max_deg']} must be in (0, 25] (the servos' range)")
        for key in ("stale_s", "settle_mm", "settle_hold_s", "settle_max_s"):
            if not p[key] > 0:
                raise ValueError(f"{key} = {p[key]} must be > 0")

    def setup(self):
        self.ctrl = self._controller()
        self.theta = np.zeros(N_ACTUATORS)
        self.ctrl.reset(self.theta)
        self.z_ref = np.zeros(N_ACTUATORS)
        self.ref_seq = None
        self.refusal = ""
        self.since = 0.0  # time the shape has been at the reference
        self.tracked = 0.0  # time tracking the reference in force
        self.write("control.mode", self.p["mode"])
        self.write("control.z_ref", self.z_ref)
        self.write("control.theta_cmd", self.theta)

    def _controller(self) -> shape.ShapeController:
        p, lim = self.p, self.p["theta_max_deg"]
        ff = shape.Feedforward.load(p["feedforward_map"], theta_max=lim) if p["feedforward_map"] else None
        if p["mode"] == "adaptive":
            g0, play = (ff.slope(), ff.backlash) if ff else (np.full(N_ACTUATORS, p["g0_mm_per_deg"]),
                                                          p["backlash_deg"])
            return shape.Adaptive(g0, backlash_deg=play, theta_max=lim)
        if p["mode"] == "pid":
            return shape.PID(theta_max=lim)
        return ff

    def step(self):
        self._take_reference()
        z = self.read("vision.z")
        valid = self.value("vision.valid")
        servos = self.value("servos.safe")
        why = (self.silent("vision.z", self.p["stale_s"])
               or ("no vision.valid yet" if valid is None else "" if np.any(valid) else "no station valid")
               or ("no servos.safe yet" if servos is None else servos and f"servos in their safe state ({servos})"))
        if why:
            self._status(f"holding: {why}")
            self._settled(None)
            return  # the last command stays with the servos
        theta = self.ctrl.update(self.z_ref, z.value, np.asarray(valid, bool), 1.0 / self.rate_hz)
        lim = self.p["theta_max_deg"]
        if np.all(np.isfinite(theta)):  # else the last command stays
            self.theta = np.clip(theta, -lim, lim)
        err = np.where(valid, self.z_ref - z.value, np.nan)
        self.bus.write_many({"control.theta_cmd": self.theta, "control.err": err})
        self._status("tracking")
        at_limit = np.abs(self.theta) >= lim - 1e-6
        self._settled(bool(np.all(np.where(valid, (np.abs(err) <= self.p["settle_mm"]) | at_limit, True))))

    def _settled(self, there: bool | None) -> None:
        """there: at the reference this tick; None: not tracking (vision stale), which restarts both clocks."""
        dt = 1.0 / self.rate_hz
        self.since = self.since + dt if there else 0.0
        self.tracked = self.tracked + dt if there is not None else 0.0
        settled = self.since >= self.p["settle_hold_s"] or self.tracked >= self.p["settle_max_s"]
        if self.value("control.settled") != settled:
            self.write("control.settled", settled)

    def _take_reference(self) -> None:
        s = self.read("opt.z_ref")
        if s is None or s.seq == self.ref_seq:
            return
        self.ref_seq = s.seq
        ref = np.asarray(s.value, float)
        if ref.shape != (N_ACTUATORS,) or not np.all(np.abs(ref) <= self.p["z_max_mm"]):
            self.refusal = self.last_error = (
                f"opt.z_ref = {np.round(ref, 2).tolist()} refused: needs {N_ACTUATORS} values within "
                f"±{self.p['z_max_mm']:g} mm; keeping {np.round(self.z_ref, 2).tolist()}")
            return
        self.z_ref, self.refusal, self.since, self.tracked = ref, "", 0.0, 0.0
        self.bus.write_many({"control.z_ref": ref, "control.settled": False})

    def _status(self, text: str) -> None:
        text = f"{text}; {self.refusal}" if self.refusal else text
        if self.value("control.status") != text:
            self.write("control.status", text)
