"""What the serial-port drivers share (servos, turntable, pitot, the balance's serial stream): opening a
port by name with the driver's own error, and giving up one that failed."""

from __future__ import annotations

from typing import Any

try:
    from termios import error as TermiosError  # what pyserial's reset_input_buffer raises on a hung-up line
except ImportError:  # not POSIX: pyserial raises its SerialException only
    TermiosError = OSError

# a line that failed under a driver: pyserial's SerialException (an OSError) or termios' error
LINE_ERRORS = (OSError, TermiosError)


def open_port(name: str, baud: int, error: type[Exception], what: str = "", **kw: Any) -> Any:
    """pyserial's Serial(name, baud, **kw), or `error` saying `cannot open <what><name>: ...`."""
    import serial  # pyserial: only a real device needs it

    try:
        return serial.Serial(name, baud, **kw)
    except (serial.SerialException, ValueError) as exc:
        raise error(f"cannot open {what}{name}: {exc}") from None


def lost(port: Any, name: str, error: type[Exception], exc: BaseException) -> Exception:
    """Close a port that failed (whatever it says meanwhile) and return `error` saying `lost <name>: ...`."""
    try:
        port.close()
    except LINE_ERRORS:
        pass
    return error(f"lost {name}: {exc}")
