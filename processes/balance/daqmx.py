"""The balance's daqmx driver: the balance's bridges read by a National Instruments DAQ through NI-DAQmx.

Optional: it needs NI's `nidaqmx` package (`pip install -e ".[daqmx]"`), imported only when this driver is
selected, and either the NI-DAQmx runtime on this PC or, with `daqmx_grpc: "host:port"`, an NI gRPC Device
Server on the PC that has the DAQ (nidaqmx's own remote sessions; the channel is plain, unencrypted gRPC,
so keep it on the lab's network). The task (`daqmx_task`): one voltage channel per bridge
(`daqmx_channels`, e.g. "Dev1/ai0:5", ±`daqmx_range_v`), sampled continuously by the DAQ's clock at the
balance's `fs_hz` into a `daqmx_buffer_s` buffer; each tick reads every sample the DAQ has buffered and
maps the channels to [Fx, Fy, Mz] with the stream driver's calibration matrix and offsets
(`stream_calibration`, `stream_offsets`, one column per channel). A DAQmx error, a lost server, or no
sample for `stream_timeout_s` raises BalanceError (the process's fault state). Tested against
tests/emulators/daqmx.py, which speaks the gRPC server's protocol.
"""

from __future__ import annotations

import collections
import time
from typing import Any

import numpy as np

from .stream import BalanceError
from .wire import calibrate

PARAMS = {"daqmx_channels": "Dev1/ai0:5", "daqmx_range_v": 10.0, "daqmx_buffer_s": 10.0,
          "daqmx_grpc": "",  # host:port of the NI gRPC Device Server that has the DAQ; '' = NI-DAQmx here
          "daqmx_task": "balance"}


def _channel_with_deadline(grpc: Any, address: str, timeout_s: float) -> Any:
    """A gRPC channel on which every call without a deadline of its own (nidaqmx sets none) gets timeout_s:
    a server that takes the connection and then says nothing is silence, not a hang. (A default timeout in
    the channel's service config would do, but grpcio 1.86 failed every call at once with one under 2 s.)"""
    fields = ("method", "timeout", "metadata", "credentials", "wait_for_ready", "compression")

    class Details(collections.namedtuple("Details", fields), grpc.ClientCallDetails):
        pass

    class Deadline(grpc.UnaryUnaryClientInterceptor):
        def intercept_unary_unary(self, continuation, details, request):
            if details.timeout is None:
                details = Details(*(timeout_s if f == "timeout" else getattr(details, f, None) for f in fields))
            return continuation(details, request)

    return grpc.intercept_channel(grpc.insecure_channel(address), Deadline())


def check_params(p: dict[str, Any]) -> None:
    """ValueError naming the daqmx_* parameter that is wrong."""
    if not (isinstance(p["daqmx_channels"], str) and p["daqmx_channels"].strip()):
        raise ValueError(f"daqmx_channels = {p['daqmx_channels']!r} must name the DAQ's channels, e.g. 'Dev1/ai0:5'")
    for key in ("daqmx_range_v", "daqmx_buffer_s"):
        if not p[key] > 0:
            raise ValueError(f"{key} = {p[key]} must be > 0")
    host, _, port = p["daqmx_grpc"].rpartition(":")
    if p["daqmx_grpc"] and not (host and port.isdigit() and 0 < int(port) < 65536):
        raise ValueError(f"daqmx_grpc = {p['daqmx_grpc']!r} must be host:port of an NI gRPC Device Server, "
                         "or '' for NI-DAQmx on this PC")
    if not p["daqmx_task"]:
        raise ValueError("daqmx_task must name the DAQmx task")


class Device:
    def __init__(self, p: dict[str, Any]) -> None:
        remote = p["daqmx_grpc"]
        try:
            import nidaqmx
            from nidaqmx.constants import AcquisitionType
            from nidaqmx.stream_readers import AnalogMultiChannelReader

            if remote:
                import grpc
        except ImportError as exc:
            raise BalanceError(f"the daqmx driver needs NI's nidaqmx package{' with gRPC' if remote else ''} "
                               f"(pip install -e \".[daqmx]\"): {exc}") from None
        self.C, self.b = np.asarray(p["stream_calibration"], float), np.asarray(p["stream_offsets"], float)
        self.timeout_s = float(p["stream_timeout_s"])
        self._errors = nidaqmx.errors.Error  # DaqError, and a missing runtime or a lost server (RpcError)
        self._where = f"{p['daqmx_channels']}" + (f" (NI gRPC Device Server {remote})" if remote else "")
        fs, v = float(p["fs_hz"]), float(p["daqmx_range_v"])
        self._channel = _channel_with_deadline(grpc, remote, self.timeout_s) if remote else None
        options = nidaqmx.GrpcSessionOptions(self._channel, p["daqmx_task"]) if remote else None
        self.task = None
        try:
            self.task = nidaqmx.Task(p["daqmx_task"], grpc_options=options)
            self.task.ai_channels.add_ai_voltage_chan(p["daqmx_channels"], min_val=-v, max_val=v)
            self.n = self.task.number_of_channels
            if self.C.shape != (3, self.n):
                raise BalanceError(f"stream_calibration must be 3 x {self.n} for the {self.n} channels of "
                                   f"{p['daqmx_channels']}, got {self.C.shape}")
            self.task.timing.cfg_samp_clk_timing(fs, sample_mode=AcquisitionType.CONTINUOUS,
                                                 samps_per_chan=int(fs * p["daqmx_buffer_s"]))
            self.reader = AnalogMultiChannelReader(self.task.in_stream)
            self.reader.verify_array_shape = False  # sized from number_of_channels: one request less per tick
            self.task.start()
        except BalanceError:
            self.close()
            raise
        except self._errors as exc:
            self.close()
            raise BalanceError(f"NI-DAQmx refused the task on {self._where}: {exc}") from None
        self._heard = time.monotonic()

    def samples(self, n: int) -> np.ndarray:
        """Every sample buffered since the last call (k, 3) [Fx, Fy, Mz]."""
        try:
            k = self.task.in_stream.avail_samp_per_chan
            data = np.zeros((self.n, k))
            if k:
                self.reader.read_many_sample(data, number_of_samples_per_channel=k, timeout=0.0)
        except self._errors as exc:
            raise BalanceError(f"NI-DAQmx read on {self._where} failed: {exc}") from None
        now = time.monotonic()
        if k:
            self._heard = now
        elif now - self._heard > self.timeout_s:
            raise BalanceError(f"no DAQ sample from {self._where} for {now - self._heard:.2f} s (timeout {self.timeout_s:g} s)")
        return calibrate(data.T, self.C, self.b)

    def close(self) -> None:
        try:
            if self.task is not None:
                self.task.close()
        except self._errors:
            pass  # a task on a server that is gone: nothing left to release
        finally:
            self.task = None
            if self._channel is not None:
                self._channel.close()
