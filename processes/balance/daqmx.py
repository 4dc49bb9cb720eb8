"""The balance's daqmx driver: the balance's bridges read by a National Instruments DAQ through NI-DAQmx.

Optional: it needs NI's `nidaqmx` package and the NI-DAQmx runtime (`pip install -e ".[daqmx]"`), and
both are imported only when this driver is selected. The task: one voltage channel per bridge
(`daqmx_channels`, e.g. "Dev1/ai0:5", ±`daqmx_range_v`), sampled continuously by the DAQ's clock at the
balance's `fs_hz`; each tick reads every sample the DAQ has buffered and maps the channels to
[Fx, Fy, Mz] with the stream driver's calibration matrix and offsets (`stream_calibration`,
`stream_offsets`, one column per channel). A DAQmx error, or no sample for `stream_timeout_s`, raises
BalanceError (the process's fault state). There is no NI emulator to test this against: it is checked
here only for its clear refusal when NI-DAQmx is missing.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from .stream import BalanceError
from .wire import calibrate

PARAMS = {"daqmx_channels": "Dev1/ai0:5", "daqmx_range_v": 10.0, "daqmx_buffer_s": 10.0}


class Device:
    def __init__(self, p: dict[str, Any]) -> None:
        try:
            import nidaqmx
            from nidaqmx.constants import AcquisitionType
            from nidaqmx.stream_readers import AnalogMultiChannelReader
        except ImportError as exc:
            raise BalanceError(f"the daqmx driver needs NI's nidaqmx package and the NI-DAQmx runtime "
                               f"(pip install -e \".[daqmx]\"): {exc}") from None
        self.C, self.b = np.asarray(p["stream_calibration"], float), np.asarray(p["stream_offsets"], float)
        self.timeout_s, self._errors = float(p["stream_timeout_s"]), nidaqmx.errors.DaqError
        fs, v = float(p["fs_hz"]), float(p["daqmx_range_v"])
        try:
            self.task = nidaqmx.Task()
            self.task.ai_channels.add_ai_voltage_chan(p["daqmx_channels"], min_val=-v, max_val=v)
            self.n = self.task.number_of_channels
            if self.C.shape != (3, self.n):
                raise BalanceError(f"stream_calibration must be 3 x {self.n} for the {self.n} channels of "
                                   f"{p['daqmx_channels']}, got {self.C.shape}")
            self.task.timing.cfg_samp_clk_timing(fs, sample_mode=AcquisitionType.CONTINUOUS,
                                                 samps_per_chan=int(fs * p["daqmx_buffer_s"]))
            self.reader = AnalogMultiChannelReader(self.task.in_stream)
            self.task.start()
        except self._errors as exc:
            raise BalanceError(f"NI-DAQmx refused the task on {p['daqmx_channels']}: {exc}") from None
        self._heard = time.monotonic()

    def samples(self, n: int) -> np.ndarray:
        """Every sample buffered since the last call (k, 3) [Fx, Fy, Mz]."""
        try:
            k = self.task.in_stream.avail_samp_per_chan
            data = np.zeros((self.n, k))
            if k:
                self.reader.read_many_sample(data, number_of_samples_per_channel=k, timeout=0.0)
        except self._errors as exc:
            raise BalanceError(f"NI-DAQmx read failed: {exc}") from None
        now = time.monotonic()
        if k:
            self._heard = now
        elif now - self._heard > self.timeout_s:
            raise BalanceError(f"no DAQ sample for {now - self._heard:.2f} s (timeout {self.timeout_s:g} s)")
        return calibrate(data.T, self.C, self.b)

    def close(self) -> None:
        self.task.close()
