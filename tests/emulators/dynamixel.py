"""A bus of Dynamixel X-series servos on a pseudo-terminal, speaking protocol 2.0, for driver tests.

Each servo has a control table (the X-series addresses of processes/servos/dynamixel.py's register map)
and answers PING, READ, WRITE, SYNC_READ and SYNC_WRITE as a real one does at Status Return Level 2;
with torque on, Present Position follows Goal Position at once. What a test can make go wrong:
`silent` ids never answer, `hardware_error(id, bits)` sets Hardware Error Status and the alert bit,
`reboot(id)` restarts a servo as a brown-out does (torque off, goal reset to where it stands),
`lose` drops the next instruction packets (lost on the line), `corrupt` flips a byte of the next
answers' CRC, `cut` ids stop each answer short and then the bus stays silent, `short` ids answer a
READ or SYNC_READ with a byte of data too few, `garbage` is sent before every answer, and `chunk`
splits answers into pieces written apart. Every instruction packet received is kept in `received`.
"""

from __future__ import annotations

import threading
import time

from processes.servos import protocol2 as p2
from processes.servos.protocol2 import Inst

from .base import PtyEmulator

MODEL_XM430_W350 = 1020
TORQUE_ENABLE, HARDWARE_ERROR, GOAL, PRESENT = 64, 70, 116, 132
TABLE_SIZE = 256


class DynamixelBus(PtyEmulator):
    def __init__(self, ids: list[int], model: int = MODEL_XM430_W350) -> None:
        super().__init__()
        self.tables = {i: bytearray(TABLE_SIZE) for i in ids}
        for t in self.tables.values():
            t[0:2] = model.to_bytes(2, "little")
            t[6] = 52  # firmware version
            t[GOAL:GOAL + 4] = t[PRESENT:PRESENT + 4] = (2048).to_bytes(4, "little")
        self.silent: set[int] = set()
        self.lose = 0  # instruction packets still to drop unheard
        self.corrupt = 0  # answers still to send with a broken CRC
        self.cut: set[int] = set()  # their answers stop 3 bytes short, and no other answer follows
        self.short: set[int] = set()  # their READ and SYNC_READ answers lack their last byte of data
        self.garbage = b""
        self.chunk = 0  # bytes per write of an answer (0: whole)
        self.received: list[p2.Packet] = []
        self.raw = bytearray()  # every byte received
        self._parser = p2.Parser()
        self._lock = threading.Lock()

    # --- what a test reads and sets
    def position(self, dxl_id: int, address: int = GOAL) -> int:
        with self._lock:
            return int.from_bytes(self.tables[dxl_id][address:address + 4], "little", signed=True)

    def hardware_error(self, dxl_id: int, bits: int) -> None:
        with self._lock:
            self.tables[dxl_id][HARDWARE_ERROR] = bits

    def reboot(self, dxl_id: int) -> None:
        """What a brown-out does: torque off, no hardware error, the goal reset to where the servo stands."""
        with self._lock:
            t = self.tables[dxl_id]
            t[TORQUE_ENABLE] = t[HARDWARE_ERROR] = 0
            t[GOAL:GOAL + 4] = t[PRESENT:PRESENT + 4]

    # --- the servos
    def on_bytes(self, data: bytes) -> None:
        self.raw += data
        for pkt in self._parser.feed(data):
            if pkt.inst != Inst.STATUS:
                self.received.append(pkt)
                if self.lose:
                    self.lose -= 1
                else:
                    self._answer(pkt)

    def _answer(self, pkt: p2.Packet) -> None:
        with self._lock:
            answers = self._handle(pkt)
        for a in answers:
            if self.corrupt:
                self.corrupt -= 1
                a = a[:-1] + bytes([a[-1] ^ 0xFF])
            cut = a[4] in self.cut
            a = self.garbage + (a[:-3] if cut else a)
            step = self.chunk or len(a)
            for k in range(0, len(a), step):
                self.write(a[k:k + step])
                if self.chunk:
                    time.sleep(0.0005)
            if cut:
                return  # the servos after it wait for the end of its answer: silence

    def _status(self, dxl_id: int, error: int = 0, params: bytes = b"") -> list[bytes]:
        if dxl_id in self.silent:
            return []
        alert = p2.ALERT if self.tables[dxl_id][HARDWARE_ERROR] else 0
        return [p2.status(dxl_id, error | alert, params)]

    def _data(self, dxl_id: int, addr: int, n: int) -> list[bytes]:
        """The status of a READ or SYNC_READ of n bytes at addr."""
        data = bytes(self.tables[dxl_id][addr:addr + n])
        return self._status(dxl_id, 0, data[:-1] if dxl_id in self.short else data)

    def _handle(self, pkt: p2.Packet) -> list[bytes]:
        prm = pkt.params
        if pkt.inst == Inst.SYNC_WRITE:
            addr, n = int.from_bytes(prm[0:2], "little"), int.from_bytes(prm[2:4], "little")
            for k in range(4, len(prm) - n + 1, n + 1):
                if prm[k] in self.tables:
                    self._store(prm[k], addr, prm[k + 1:k + 1 + n])
            return []
        if pkt.inst == Inst.SYNC_READ:
            addr, n = int.from_bytes(prm[0:2], "little"), int.from_bytes(prm[2:4], "little")
            out = []
            for i in prm[4:]:
                if i in self.tables:
                    out += self._data(i, addr, n)
            return out
        targets = list(self.tables) if pkt.id == p2.BROADCAST else [pkt.id] if pkt.id in self.tables else []
        out = []
        for i in targets:
            t = self.tables[i]
            if pkt.inst == Inst.PING:
                out += self._status(i, 0, bytes(t[0:2]) + bytes(t[6:7]))
            elif pkt.inst == Inst.READ and len(prm) == 4:
                addr, n = int.from_bytes(prm[0:2], "little"), int.from_bytes(prm[2:4], "little")
                out += self._data(i, addr, n) if addr + n <= TABLE_SIZE else \
                    self._status(i, 7)  # access error: past the table
            elif pkt.inst == Inst.WRITE and len(prm) >= 3:
                addr = int.from_bytes(prm[0:2], "little")
                if addr + len(prm) - 2 > TABLE_SIZE:
                    out += self._status(i, 7)
                else:
                    self._store(i, addr, prm[2:])
                    out += self._status(i) if pkt.id != p2.BROADCAST else []
            else:
                out += self._status(i, 2)  # instruction error
        return out

    def _store(self, dxl_id: int, addr: int, data: bytes) -> None:
        t = self.tables[dxl_id]
        t[addr:addr + len(data)] = data
        if t[TORQUE_ENABLE]:
            t[PRESENT:PRESENT + 4] = t[GOAL:GOAL + 4]
