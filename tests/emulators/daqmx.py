"""NI gRPC Device Server's NI-DAQmx service on loopback, with one simulated DAQ (`Dev1`, 16 AI channels).

It speaks the protocol that `nidaqmx` uses with `grpc_options` (NI's own `nidaqmx_grpc.NiDAQmx` service,
from the stubs that ship with nidaqmx): CreateTask, CreateAIVoltageChan, CfgSampClkTiming, StartTask, the
task and read attributes the balance's daqmx driver asks for, ReadAnalogF64, StopTask, ClearTask,
GetErrorString. Refusals carry NI-DAQmx error codes as the real server does (the `ni-error` trailing
metadata, or a read's status).

`volts` is what every channel reads (one value per channel, from ai0); what a test can make go wrong:
`silent` (the sample clock stops: no new samples), `hung` (reads get no answer: the server took the call
and says nothing), `read_error` (an NI-DAQmx error code every read returns), and a buffer overrun when the
reader falls behind by more than the task's buffer.
"""

from __future__ import annotations

import re
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import grpc
from nidaqmx._stubs import nidaqmx_pb2 as pb
from nidaqmx._stubs import nidaqmx_pb2_grpc as pb_grpc

N_AI = 16
NUM_CHANS, AVAIL_SAMP_PER_CHAN, READ_NUM_CHANS = 0x2181, 0x1223, 0x217B  # task and read attributes (ids)
NAME, CHANNELS, DEVICES = 0x1276, 0x1273, 0x230E  # the task's string attributes
DRIVER_VERSION = {0x1272: 2025, 0x1923: 3, 0x2F22: 0}  # system info: major, minor, update
ERRORS = {  # NI-DAQmx error codes and their messages (NI's wording)
    -200220: "Device identifier is invalid.",
    -200170: "Physical channel specified does not exist on this device.",
    -200279: "The application is not able to keep up with the hardware acquisition.",
    -200088: "Task specified is invalid or does not exist.",
    -200077: "Requested value is not a supported value for this property.",
    -201003: "Device cannot be accessed. Possible causes: device is no longer present in the system.",
}


@dataclass
class Task:
    name: str
    channels: list[int] = field(default_factory=list)
    rate: float = 0.0
    buffer: int = 0
    started: bool = False
    clock_t: float = 0.0  # the sample clock's time of the last sample counted
    available: int = 0  # samples acquired and not yet read, per channel
    overrun: bool = False


class DaqmxServer(pb_grpc.NiDAQmxServicer):
    def __init__(self) -> None:
        self.volts = [0.0] * N_AI
        self.silent = self.hung = False
        self.read_error = 0
        self.reads = 0
        self.tasks: dict[int, Task] = {}
        self._ids = iter(range(1, 1 << 30))
        self._lock = threading.Lock()
        self._server = grpc.server(ThreadPoolExecutor(max_workers=4))
        pb_grpc.add_NiDAQmxServicer_to_server(self, self._server)
        self.address = f"127.0.0.1:{self._server.add_insecure_port('127.0.0.1:0')}"

    def __enter__(self) -> DaqmxServer:
        self._server.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._server.stop(grace=None).wait(5)

    # ------------------------------------------------------------------ helpers
    @staticmethod
    def _fail(context: grpc.ServicerContext, code: int) -> None:
        context.set_trailing_metadata((("ni-error", str(code)),))
        context.abort(grpc.StatusCode.UNKNOWN, ERRORS[code])

    def _task(self, session, context: grpc.ServicerContext) -> Task:
        task = self.tasks.get(session.id)
        if task is None:
            self._fail(context, -200088)
        return task

    def _clock(self, task: Task) -> None:
        """Count the samples the DAQ's clock acquired since it was last looked at (none while silent)."""
        now = time.monotonic()
        n = int((now - task.clock_t) * task.rate)
        task.clock_t += n / task.rate
        if not self.silent:
            task.available += n
            if task.available > task.buffer:
                task.overrun, task.available = True, task.buffer

    # ------------------------------------------------------------------ the service
    def GetSystemInfoAttributeUInt32(self, request, context):
        return pb.GetSystemInfoAttributeUInt32Response(value=DRIVER_VERSION.get(request.attribute_raw, 0))

    def GetErrorString(self, request, context):
        return pb.GetErrorStringResponse(error_string=ERRORS.get(request.error_code, f"error {request.error_code}"))

    def CreateTask(self, request, context):
        with self._lock:
            task_id = next(self._ids)
            self.tasks[task_id] = Task(request.session_name)
        return pb.CreateTaskResponse(task=pb.session__pb2.Session(name=request.session_name, id=task_id),
                                     new_session_initialized=True)

    def CreateAIVoltageChan(self, request, context):
        task = self._task(request.task, context)
        for part in request.physical_channel.split(","):
            m = re.fullmatch(r"\s*(\w+)/ai(\d+)(?::(\d+))?\s*", part)
            if m is None or m[1] != "Dev1":
                self._fail(context, -200220)
            first, last = int(m[2]), int(m[3] or m[2])
            if not first <= last < N_AI:
                self._fail(context, -200170)
            task.channels += range(first, last + 1)
        return pb.CreateAIVoltageChanResponse()

    def GetTaskAttributeUInt32(self, request, context):
        task = self._task(request.task, context)
        if request.attribute_raw != NUM_CHANS:
            self._fail(context, -200077)
        return pb.GetTaskAttributeUInt32Response(value=len(task.channels))

    def GetTaskAttributeString(self, request, context):
        task = self._task(request.task, context)
        names = {NAME: task.name, CHANNELS: ", ".join(f"Dev1/ai{c}" for c in task.channels),
                 DEVICES: "Dev1" if task.channels else ""}
        if request.attribute_raw not in names:
            self._fail(context, -200077)
        return pb.GetTaskAttributeStringResponse(value=names[request.attribute_raw])

    def CfgSampClkTiming(self, request, context):
        task = self._task(request.task, context)
        if not 0 < request.rate <= 250e3:
            self._fail(context, -200077)
        task.rate, task.buffer = request.rate, max(request.samps_per_chan, 1)
        return pb.CfgSampClkTimingResponse()

    def StartTask(self, request, context):
        task = self._task(request.task, context)
        task.started, task.clock_t, task.available, task.overrun = True, time.monotonic(), 0, False
        return pb.StartTaskResponse()

    def StopTask(self, request, context):
        self._task(request.task, context).started = False
        return pb.StopTaskResponse()

    def ClearTask(self, request, context):
        self._task(request.task, context)
        del self.tasks[request.task.id]
        return pb.ClearTaskResponse()

    def _hang(self, context: grpc.ServicerContext) -> None:
        while self.hung and context.is_active():  # until the caller gives up or the server answers again
            time.sleep(0.005)

    def GetReadAttributeUInt32(self, request, context):
        self._hang(context)
        task = self._task(request.task, context)
        if request.attribute_raw == READ_NUM_CHANS:
            return pb.GetReadAttributeUInt32Response(value=len(task.channels))
        if request.attribute_raw != AVAIL_SAMP_PER_CHAN:
            self._fail(context, -200077)
        if task.started:
            self._clock(task)
        return pb.GetReadAttributeUInt32Response(value=task.available)

    def ReadAnalogF64(self, request, context):
        self._hang(context)
        task = self._task(request.task, context)
        self.reads += 1
        if self.read_error:
            return pb.ReadAnalogF64Response(status=self.read_error)
        if task.overrun:
            return pb.ReadAnalogF64Response(status=-200279)
        self._clock(task)
        k = min(request.num_samps_per_chan, task.available, request.array_size_in_samps // len(task.channels))
        task.available -= k
        # grouped by channel, the layout the driver's AnalogMultiChannelReader asks for
        data = [self.volts[c] for c in task.channels for _ in range(k)]
        return pb.ReadAnalogF64Response(read_array=data, samps_per_chan_read=k)
