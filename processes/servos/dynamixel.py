"""The servos' Dynamixel driver: 12 servos on an RS-485 bus, protocol 2.0 (protocol2.py), over pyserial.

Each tick one SYNC_WRITE sends the 12 goal positions (if the command changed) and one SYNC_READ takes
the 12 present positions back. Every `dynamixel_refresh_s` a tick also sends the goals unchanged (a
SYNC_WRITE has no answer: one lost on the line would stand until the command changed) and reads every
servo's Torque Enable back: a servo that browned out and rebooted has torque off (and its goal reset).
Such a servo is a `ServoError` on every tick, and its torque is not turned back on: a servo that
restarts by itself must not then move by itself (as a machine after a power loss, IEC 60204-1 §7.5).
Restarting the process re-enables it, where it is: setup sets each goal to the present position before
it turns torque on. The register map is the X series' (XM430, XH430, ...; ROBOTIS e-Manual
control tables) and can be changed in the params (`dynamixel_registers`: name -> [address, bytes]):

| register              | address | bytes |
|-----------------------|---------|-------|
| torque_enable         | 64      | 1     |
| hardware_error_status | 70      | 1     |
| goal_position         | 116     | 4     |
| present_position      | 132     | 4     |

Angles: ticks = center + direction · (theta + offset) · ticks_per_rev / 360, per servo (offset: the
angle the horn reads at the linkage's zero; direction ±1). The ±theta_max_deg limit is applied here,
to whatever the caller asks, before anything is sent. A servo that does not answer (after `retries`
more tries, each waiting `timeout_s`), a garbled answer, or a status with an error raises `ServoError`
naming the servo; the process shows it as a fault and tries again on the next tick.

An I/O error on the port (an unplugged USB adapter, a line hung up) closes it and is a `ServoError`
saying `lost <port>: ...`; each later tick tries to open it again (`cannot open <port>: ...` until it is
back: a udev by-id link finds a replugged adapter under its old name). The servos kept their power but
went unseen meanwhile: the first tick on the reopened port writes nothing; it reads the present positions
and the torque back (the refresh's check: a servo that rebooted meanwhile is limp, and a fault as above),
and the goals are sent from the next tick on, as after any change of the command.
"""

from __future__ import annotations

import time
from typing import Any, Callable

import numpy as np

from processes.serial_line import LINE_ERRORS, lost, open_port

from . import protocol2 as p2

REGISTERS = {"torque_enable": [64, 1], "hardware_error_status": [70, 1], "goal_position": [116, 4],
             "present_position": [132, 4]}
CODECS = {"2.0": p2}  # dynamixel_protocol -> the codec module (ServoBus)
PARAMS = {
    "dynamixel_port": "/dev/ttyUSB0",  # the RS-485 adapter (see README "Running on a real rig": latency timer)
    "dynamixel_baud": 1_000_000,
    "dynamixel_ids": list(range(1, 13)),  # servo id of each actuator station, root to tip
    "dynamixel_offset_deg": [0.0] * 12,
    "dynamixel_direction": [1] * 12,
    "dynamixel_ticks_per_rev": 4096,
    "dynamixel_center": 2048,  # ticks at theta + offset = 0
    "dynamixel_timeout_s": 0.02,  # for an answer (a 12-servo SYNC_READ at 1 Mbaud takes ~2 ms)
    "dynamixel_retries": 2,
    "dynamixel_protocol": "2.0",  # the codec (CODECS)
    # s (of the ticks' dt) between refreshes: the goals re-sent, Torque Enable read back. At 1 Mbaud (10 bits a
    # byte) a tick's SYNC_READ of 12 positions is 26 + 12·15 = 206 bytes, 2.1 ms of the 5 ms tick at 200 Hz, and
    # the SYNC_WRITE of 12 goals 74 bytes, 0.7 ms, sent anyway whenever the 60 Hz command changed. The torque
    # read is 26 + 12·12 = 170 bytes and a second answer to wait for (a refresh tick: up to 450 bytes, 4.5 ms):
    # not for every tick. Once in 20 it costs 2.4 % of the bus and leaves a lost goal or a reboot unseen for
    # 0.1 s at most
    "dynamixel_refresh_s": 0.1,
    "dynamixel_registers": REGISTERS,
}


def check_params(p: dict[str, Any], n: int = 12) -> None:
    """ValueError naming the dynamixel_* parameter that is wrong."""
    ids = p["dynamixel_ids"]
    if not (isinstance(ids, list) and len(ids) == n and len(set(ids)) == n
            and all(isinstance(i, int) and 0 <= i <= p2.MAX_ID for i in ids)):
        raise ValueError(f"dynamixel_ids = {ids} must be {n} different ids in 0..{p2.MAX_ID}")
    for key in ("dynamixel_offset_deg", "dynamixel_direction"):
        v = p[key]
        if not (isinstance(v, list) and len(v) == n and all(isinstance(x, (int, float)) for x in v)):
            raise ValueError(f"{key} = {v} must be {n} numbers")
    if not all(d in (1, -1) for d in p["dynamixel_direction"]):
        raise ValueError(f"dynamixel_direction = {p['dynamixel_direction']} must be 1 or -1 per servo")
    reg = p["dynamixel_registers"]
    bad = [k for k, v in reg.items() if k not in REGISTERS or not (isinstance(v, list) and len(v) == 2
                                                                     and 0 <= v[0] < 0xFFFF and v[1] in (1, 2, 4))]
    if not isinstance(reg, dict) or bad:
        raise ValueError(f"dynamixel_registers: {bad or reg} must map {', '.join(REGISTERS)} to [address, 1|2|4 bytes]")
    if p["dynamixel_protocol"] not in CODECS:
        raise ValueError(f"dynamixel_protocol = {p['dynamixel_protocol']!r} is not one of {', '.join(CODECS)}")
    if not (p["dynamixel_timeout_s"] > 0 and p["dynamixel_refresh_s"] > 0
            and isinstance(p["dynamixel_retries"], int) and p["dynamixel_retries"] >= 0
            and isinstance(p["dynamixel_baud"], int) and p["dynamixel_baud"] > 0
            and p["dynamixel_ticks_per_rev"] > 0 and isinstance(p["dynamixel_port"], str)):
        raise ValueError("dynamixel_timeout_s must be > 0, dynamixel_refresh_s > 0, dynamixel_retries an integer "
                         ">= 0, dynamixel_baud and dynamixel_ticks_per_rev > 0 and dynamixel_port a path")


class ServoError(RuntimeError):
    """A servo did not answer, answered garbage, or reported an error; the message names it."""


class ServoBus:
    """Transactions on a byte port (pyserial's Serial, or anything with write/read/in_waiting) in a pluggable
    codec: a module with protocol2.py's packet builders (ping, read, write, sync_read, sync_write), `Parser`
    (with `unfinished`), `error_text`, `ALERT` and `Inst.STATUS`. Protocol 2.0 is the one provided."""

    def __init__(self, port: Any, timeout_s: float = 0.02, retries: int = 2, codec: Any = p2) -> None:
        if not timeout_s > 0 or retries < 0:
            raise ValueError(f"timeout_s = {timeout_s} must be > 0 and retries = {retries} >= 0")
        self.port, self.timeout_s, self.retries, self.codec = port, float(timeout_s), int(retries), codec
        self.parser = codec.Parser()

    def transact(self, packet: bytes, ids: list[int], what: str, length: int | None = None) -> dict[int, p2.Packet]:
        """Send packet and collect one status from each of ids (none for []), each with `length` bytes of data
        if given; retried whole on a miss."""
        missing: list[int] = list(ids)
        for _ in range(self.retries + 1):
            self.port.reset_input_buffer()
            self.parser = self.codec.Parser()  # a stale half packet must not swallow the new answers
            self.port.write(packet)
            if not ids:
                return {}
            got = self._collect(set(ids))
            missing = [i for i in ids if i not in got]
            if not missing:
                for i in ids:
                    if got[i].error & 0x7F:
                        raise ServoError(f"servo {i} refused {what}: {self.codec.error_text(got[i].error)}")
                    if length is not None and len(got[i].params) != length:
                        raise ServoError(f"servo {i} answered {what} with {len(got[i].params)} bytes of data "
                                         "(a wrong length)")
                return got
        dropped = self.parser.crc_errors + self.parser.garbage
        cut = self.parser.unfinished()
        raise ServoError(f"servo{'s' if len(missing) > 1 else ''} {', '.join(map(str, missing))} did not answer "
                         f"{what} within {1e3 * self.timeout_s:g} ms ({self.retries + 1} tries"
                         + (f"; {dropped} bytes of garbage or bad CRC dropped" if dropped else "")
                         + (f"; the last try ended in {cut}" if cut else "") + ")")

    def _collect(self, ids: set[int]) -> dict[int, p2.Packet]:
        got: dict[int, p2.Packet] = {}
        end = time.monotonic() + self.timeout_s
        while len(got) < len(ids) and time.monotonic() < end:
            data = self.port.read(max(1, self.port.in_waiting))
            for pkt in self.parser.feed(data):
                if pkt.inst == self.codec.Inst.STATUS and pkt.id in ids and pkt.id not in got:
                    got[pkt.id] = pkt
        return got

    def ping(self, dxl_id: int) -> p2.Packet:
        return self.transact(self.codec.ping(dxl_id), [dxl_id], "PING")[dxl_id]

    def read(self, dxl_id: int, address: int, length: int) -> bytes:
        return self.transact(self.codec.read(dxl_id, address, length), [dxl_id],
                             f"READ of {length} bytes at {address}", length)[dxl_id].params

    def write(self, dxl_id: int, address: int, data: bytes) -> None:
        self.transact(self.codec.write(dxl_id, address, data), [dxl_id], f"WRITE at {address}")

    def sync_write(self, address: int, length: int, data: dict[int, bytes]) -> None:
        self.transact(self.codec.sync_write(address, length, data), [], "SYNC_WRITE")

    def sync_read(self, address: int, length: int, ids: list[int]) -> dict[int, p2.Packet]:
        return self.transact(self.codec.sync_read(address, length, ids), ids,
                             f"SYNC_READ of {length} bytes at {address}", length)


class Angles:
    """theta (deg) <-> ticks per servo, with the ±theta_max limit on the way out (pure)."""

    def __init__(self, offset_deg, direction, theta_max_deg: float, ticks_per_rev: int = 4096,
                 center: int = 2048) -> None:
        self.offset, self.direction = np.asarray(offset_deg, float), np.asarray(direction, float)
        if self.offset.shape != self.direction.shape or not np.all(np.abs(self.direction) == 1):
            raise ValueError(f"offset_deg {offset_deg} and direction {direction} must be one per servo, "
                             "directions ±1")
        self.theta_max, self.scale, self.center = float(theta_max_deg), ticks_per_rev / 360.0, int(center)

    def ticks(self, theta_deg) -> np.ndarray:
        """Goal ticks of theta (deg), held to ±theta_max first; ValueError on a wrong shape or NaN."""
        theta = np.asarray(theta_deg, float)
        if theta.shape != self.offset.shape or not np.all(np.isfinite(theta)):
            raise ValueError(f"theta_cmd {theta} must be {self.offset.size} finite angles")
        theta = np.clip(theta, -self.theta_max, self.theta_max)
        return np.rint(self.center + self.direction * (theta + self.offset) * self.scale).astype(np.int64)

    def degrees(self, ticks) -> np.ndarray:
        return self.direction * (np.asarray(ticks, float) - self.center) / self.scale - self.offset


class Device:
    """The servos process's device: `command(theta_cmd)`, `step(dt) -> theta` as the servos report it."""

    def __init__(self, p: dict[str, Any], write: Callable[[str, Any], int], port: Any = None) -> None:
        reg = {**REGISTERS, **p["dynamixel_registers"]}
        self.reg = {name: (int(a), int(n)) for name, (a, n) in reg.items()}
        self.ids = [int(i) for i in p["dynamixel_ids"]]
        self.angles = Angles(p["dynamixel_offset_deg"], p["dynamixel_direction"], p["theta_max_deg"],
                             p["dynamixel_ticks_per_rev"], p["dynamixel_center"])
        self.name, self._baud, self._read_s = p["dynamixel_port"], p["dynamixel_baud"], min(0.005, p["dynamixel_timeout_s"])
        self.bus = ServoBus(self._open() if port is None else port, p["dynamixel_timeout_s"], p["dynamixel_retries"],
                            CODECS[p["dynamixel_protocol"]])
        self.refresh_s = float(p["dynamixel_refresh_s"])
        self._refresh_in = self.refresh_s  # s of ticks to the next refresh (module docstring)
        self._goal: np.ndarray | None = None
        self._sent: np.ndarray | None = None
        self._limp: list[int] = []  # servos the last refresh found with torque off
        self._reopened = False  # the port was opened again: read back before anything is written
        for i in self.ids:
            self.bus.ping(i)  # every servo there, or a ServoError naming the first one missing
        # torque on where each servo stands: whatever goal a reboot, an earlier run or the goals sent while it
        # was limp left in it, turning torque on must not move it
        present, _ = self._read("present_position")
        goal, n = self.reg["goal_position"]
        torque, m = self.reg["torque_enable"]
        for i in self.ids:
            self.bus.write(i, goal, present[i].to_bytes(n, "little", signed=True))
            self.bus.write(i, torque, (1).to_bytes(m, "little"))

    def command(self, theta_cmd: np.ndarray) -> None:
        self._goal = self.angles.ticks(theta_cmd)

    def _open(self) -> Any:
        # a read returns as soon as a byte is there, or after this: the answer wait is ServoBus's
        return open_port(self.name, self._baud, ServoError, timeout=self._read_s)

    def step(self, dt: float) -> np.ndarray:
        if self.bus.port is None:  # lost: tried again each tick, so a replugged adapter is taken back
            self.bus.port = self._open()
            self._reopened = True
        try:
            return self._step(dt)
        except LINE_ERRORS as exc:  # unplugged, hung up
            error = lost(self.bus.port, self.name, ServoError, exc)
            self.bus.port, self._sent = None, None  # whether the last goals arrived is unknown: sent again
            raise error from None

    def _step(self, dt: float) -> np.ndarray:
        self._refresh_in -= dt
        # on the tick nearest the time, whatever the rounding of the dt's sum; and at once on a reopened port
        refresh = self._reopened or self._refresh_in < dt / 2
        if self._goal is not None and not self._reopened and (
                refresh or self._sent is None or not np.array_equal(self._goal, self._sent)):
            addr, n = self.reg["goal_position"]
            self.bus.sync_write(addr, n, {i: int(t).to_bytes(n, "little", signed=True)
                                          for i, t in zip(self.ids, self._goal)})
            self._sent = self._goal
        ticks, alerts = self._read("present_position")
        if refresh:
            torque, _ = self._read("torque_enable")
            self._limp = [i for i, on in torque.items() if not on]
            self._refresh_in = self.refresh_s  # only after a good check: a failed one is tried on the next tick
            self._reopened = False
        if alerts:
            a, m = self.reg["hardware_error_status"]
            bits = {i: int.from_bytes(self.bus.read(i, a, m), "little") for i in alerts}
            raise ServoError("hardware error: " + ", ".join(f"servo {i} status 0x{b:02x} ({hardware_text(b)})"
                                                             for i, b in bits.items()))
        if self._limp:  # on every tick, not only a refresh's: the fault stays in sight until a restart
            s = "s" if len(self._limp) > 1 else ""
            raise ServoError(f"servo{s} {', '.join(map(str, self._limp))} lost torque without a hardware error: "
                             "rebooted (a brown-out?) and limp; the driver does not re-enable torque by itself: "
                             "restart the servos process")
        return self.angles.degrees([ticks[i] for i in self.ids])

    def _read(self, register: str) -> tuple[dict[int, int], list[int]]:
        """One SYNC_READ of a register: {id: its value}, and the ids whose status raised the hardware alert."""
        addr, n = self.reg[register]
        got = self.bus.sync_read(addr, n, self.ids)
        return ({i: int.from_bytes(got[i].params, "little", signed=True) for i in self.ids},
                [i for i in self.ids if got[i].error & self.bus.codec.ALERT])


HARDWARE_BITS = {0: "input voltage", 2: "overheating", 3: "motor encoder", 4: "electrical shock", 5: "overload"}


def hardware_text(bits: int) -> str:
    """Hardware Error Status bits in words (X series)."""
    return ", ".join(name for b, name in HARDWARE_BITS.items() if bits >> b & 1) or "none"
