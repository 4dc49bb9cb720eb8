"""The turntable drive's command set, as assumed: ASCII lines over RS-232 (pure: text in, text out).

The paper's table was driven through its vendor's interface, which is not published. This is the
command set of a typical positioning drive, one request and one reply per line, lines ending in CR LF:

| request          | reply                 | meaning                                               |
|------------------|-----------------------|-------------------------------------------------------|
| `VEL <deg/s>`    | `OK`                  | the drive's speed limit for moves                     |
| `MOV <deg>`      | `OK`                  | move to an absolute table angle (a setpoint stream)    |
| `POS?`           | `POS <deg>`           | the encoder's table angle                              |
| `STA?`           | `STA <hex>`           | status bits: 1 moving, 2 at a limit switch, 4 fault    |
| `STOP`           | `OK`                  | stop where it is                                       |
| any refused one  | `ERR <code> <text>`   | e.g. `ERR 3 limit switch`                              |

Another drive needs only another class with the same interface (`eol`, `max_line`, `request`, `parse_ok`,
`parse_position`, `parse_status`: processes/turntable/rs232.py says what each must do), named by the rs232
driver's `table_protocol` parameter.
"""

from __future__ import annotations

import math

STATUS_BITS = {1: "moving", 2: "at a limit switch", 4: "fault"}


class ProtocolError(ValueError):
    """A reply that is not what the request calls for, or an ERR reply; the message quotes it."""


class AsciiTable:
    eol = b"\r\n"
    max_line = 64  # a reply longer than this is garbage

    def request(self, command: str, value: float | None = None) -> bytes:
        """A request line: VEL, MOV (with a finite value), POS?, STA?, STOP."""
        if command in ("VEL", "MOV"):
            if value is None or not math.isfinite(value):
                raise ValueError(f"{command} needs a finite number, got {value!r}")
            return f"{command} {value:+.4f}".encode() + self.eol
        if command in ("POS?", "STA?", "STOP") and value is None:
            return command.encode() + self.eol
        raise ValueError(f"unknown request {command!r} (with {value!r})")

    def _fields(self, line: bytes, word: str) -> list[str]:
        try:
            text = line.decode("ascii").strip()
        except UnicodeDecodeError:
            raise ProtocolError(f"reply {line!r} is not ASCII") from None
        parts = text.split()
        if parts[:1] == ["ERR"]:
            raise ProtocolError(f"the drive refused: {text}")
        if parts[:1] != [word]:
            raise ProtocolError(f"reply {text!r} where {word} was expected")
        return parts[1:]

    def parse_ok(self, line: bytes) -> None:
        if self._fields(line, "OK"):
            raise ProtocolError(f"reply {line!r} where OK was expected")

    def parse_position(self, line: bytes) -> float:
        rest = self._fields(line, "POS")
        try:
            (v,) = rest
            psi = float(v)
        except ValueError:
            raise ProtocolError(f"reply {line!r}: POS needs one number") from None
        if not math.isfinite(psi):
            raise ProtocolError(f"reply {line!r}: the position is not finite")
        return psi

    def parse_status(self, line: bytes) -> int:
        rest = self._fields(line, "STA")
        try:
            (v,) = rest
            return int(v, 16)
        except ValueError:
            raise ProtocolError(f"reply {line!r}: STA needs one hex number") from None


def status_text(bits: int) -> str:
    return ", ".join(t for b, t in STATUS_BITS.items() if bits & b) or "idle"
