"""The balance process: force samples at `fs_hz` (1 kHz), as a stream (every sample reaches the optimiser).

Like a DAQ read in buffers, each tick delivers the block of samples taken since the last one, each
stamped with its own sample time: at the default 200 Hz ticks, 5 samples a tick. One sample a tick
(`rate: 1000` in hosts.yaml) works too, but a 1 kHz wake-up costs ~20% of a core on a small VM, and
the averages the optimiser takes (seconds) gain nothing from 5 ms less delivery delay.

The device: `sim` (the twin, sim.py); `stream`, a streaming balance over UDP or a serial line
(stream.py, its frames wire.py); or `daqmx`, the bridges on an NI DAQ (daqmx.py, optional: NI-DAQmx).
A real one delivers each tick what has arrived. A stream that stops puts
the process in its `fault` state until frames come again; lost and bad frames are said in its health.
"""

from __future__ import annotations

import time

from dsim import Process, Var

from .daqmx import PARAMS as DAQMX_PARAMS
from .daqmx import check_params as check_daqmx
from .noise import ChannelNoise
from .stream import PARAMS as STREAM_PARAMS
from .stream import BalanceError, frame_format

CHANNELS = ("Fx", "Fy", "Mz")


class Balance(Process):
    rate = 200.0  # ticks (deliveries) per second; the sampling rate is fs_hz
    drivers = ("sim", "stream", "daqmx")
    params = {
        "fs_hz": 1000.0,  # sampling rate (paper §V-A: 1000 Hz)
        # per channel [Fx N, Fy N, Mz N m]; see noise.py for what each part is and why these values
        "white": [0.5, 1.5, 0.1],
        "vibration": [0.6, 2.0, 0.2],
        "slow": [0.106, 0.53, 0.03],
        "slow_tau_s": 8.0,
        "drift_per_s": [1e-4, 1e-4, 0.0],
        "mode_hz": 14.0,
        "mode_zeta": 0.04,
        "q_ref_pa": 137.8,  # the dynamic pressure at which vibration and slow are given (15 m/s, 1.225 kg/m³)
        "seed": 3,
        **STREAM_PARAMS,  # the stream driver's: source (UDP or serial), frame format, calibration (stream.py)
        **DAQMX_PARAMS,  # the daqmx driver's (an NI DAQ; the calibration is stream_calibration): daqmx.py
    }
    outputs = (
        Var("balance.F", shape=(3,), unit="N, N, N m", kind="stream",
            description="[Fx, Fy, Mz] in the balance frame: x along the chord, y normal, z spanwise"),
    )
    sim_inputs = ("truth.lift", "truth.drag", "truth.moment", "truth.alpha", "tunnel.V", "tunnel.rho")

    @classmethod
    def channels(cls, p) -> list[ChannelNoise]:
        return [ChannelNoise(white=float(p["white"][k]), vibration=float(p["vibration"][k]),
                             slow=float(p["slow"][k]), slow_tau_s=float(p["slow_tau_s"]),
                             drift_per_s=float(p["drift_per_s"][k]), mode_hz=float(p["mode_hz"]),
                             mode_zeta=float(p["mode_zeta"])) for k in range(3)]

    @classmethod
    def check_params(cls, p):
        for key in ("white", "vibration", "slow", "drift_per_s"):
            v = p[key]
            if not (isinstance(v, list) and len(v) == 3 and all(isinstance(x, (int, float)) for x in v)):
                raise ValueError(f"{key} = {v!r} must be a list of 3 numbers [Fx, Fy, Mz]")
        for name, ch in zip(CHANNELS, cls.channels(p)):
            ch.check(name)
        if not p["fs_hz"] > 0:
            raise ValueError(f"fs_hz = {p['fs_hz']} must be > 0")
        if not p["q_ref_pa"] > 0:
            raise ValueError(f"q_ref_pa = {p['q_ref_pa']} must be > 0")
        frame_format(p)
        check_daqmx(p)

    def setup(self):
        from .sim import SimBalance

        fs = self.p["fs_hz"]
        self.block = round(fs / self.rate_hz)
        if self.block < 1 or abs(self.block * self.rate_hz - fs) > 1e-6 * fs:
            raise ValueError(f"fs_hz = {fs:g} is not a whole number of samples per tick at {self.rate_hz:g} Hz")
        self.dt_ns = round(1e9 / fs)
        self._last_t = 0  # the time given to the last sample written
        if self.driver == "sim":
            self.dev = SimBalance(self, self.channels(self.p), fs, self.p["seed"], self.p["q_ref_pa"])
        else:
            self.dev = self.driver_module(self.driver).Device(self.p)

    def step(self):
        now = time.time_ns()
        block = self.from_device(lambda: self.dev.samples(self.block), BalanceError)  # a real one: what arrived
        if block is None:
            return
        problems = getattr(self.dev, "problems", None)
        if problems is not None and (said := problems()):
            self.last_error = said
        # each sample its own time, one period apart with the last now; when more came than fit since the
        # previous tick's last (a late tick, a stream that delivers in bursts or runs fast), spread evenly
        # over that gap instead: in order, and never in the future
        n = len(block)
        step = self.dt_ns if now - self._last_t >= n * self.dt_ns else max(1, (now - self._last_t) // max(n, 1))
        for k, F in enumerate(block):
            self.write("balance.F", F, now - (n - 1 - k) * step)
        if n:
            self._last_t = now

    def teardown(self):
        close = getattr(getattr(self, "dev", None), "close", None)
        if close is not None:
            close()
