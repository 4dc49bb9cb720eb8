"""Variable specs and the validation every write and every received value goes through."""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from math import isfinite, prod
from typing import Any, Callable

import numpy as np

from . import codec

DTYPES = ("float64", "int64", "bool", "str", "bytes")
KINDS = ("state", "stream", "blob")
_NUMPY = {"float64": np.dtype("<f8"), "int64": np.dtype("<i8"), "bool": np.dtype("bool")}
INT64 = (-(2**63), 2**63 - 1)
_STRUCT = {"float64": "d", "int64": "q"}
_VTYPE = {"float64": 0, "int64": 1, "bool": 2}  # dsim/_wire.c's value types (+3 for a scalar)
FEW = 64  # arrays up to this size are checked on their unpacked numbers: a few µs less than numpy's ufuncs


class VarError(ValueError):
    """A value or a variable was refused; the message names the variable, the value and the rule."""


class NoAnswer(VarError):
    """A variable's owner is not known or did not answer (yet): worth asking again, unlike a refusal."""


def _show(value: Any, limit: int = 60) -> str:
    text = repr(value.tolist()) if isinstance(value, np.ndarray) else repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


@dataclass(frozen=True)
class Var:
    """The spec of one variable: `<owner>.<name>`, dtype, shape, unit, kind and rules."""

    name: str
    dtype: str = "float64"
    shape: tuple[int, ...] = ()
    unit: str = ""
    kind: str = "state"
    limits: tuple[float, float] | None = None
    settable: bool = False
    description: str = ""
    nonfinite: bool = False  # allow NaN/inf (float64 only)
    numpy_dtype: np.dtype | None = field(default=None, init=False, repr=False, compare=False)
    _prefix: bytes = field(default=b"", init=False, repr=False, compare=False)  # codec.array_prefix of the spec
    _wire_len: int = field(default=0, init=False, repr=False, compare=False)
    _numbers: Callable | None = field(default=None, init=False, repr=False, compare=False)  # struct unpack_from
    # what dsim/_wire.c needs to check, encode and store a value of this spec, None where it has no fast path
    # (str, bytes, blobs): (vtype, prefix, wire_len, numpy dtype, nonfinite, low, high, queued, shape), vtype
    # 0..5 = float64/int64/bool arrays, then scalars
    wire_plan: tuple | None = field(default=None, init=False, repr=False, compare=False)
    # a float64 scalar without limits: a finite Python float is its canonical value and wire form as it is
    plain: bool = field(default=False, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        problems = []
        parts = self.name.split(".")
        if len(parts) < 2 or not all(p and p.replace("_", "a").isalnum() for p in parts):
            problems.append("the name must be <owner>.<name> with letters, digits and _")
        if self.dtype not in DTYPES:
            problems.append(f"dtype {self.dtype!r} is not one of {', '.join(DTYPES)}")
        if self.kind not in KINDS:
            problems.append(f"kind {self.kind!r} is not one of {', '.join(KINDS)}")
        shape = tuple(self.shape)
        if not all(isinstance(n, int) and n > 0 for n in shape):
            problems.append(f"shape {self.shape!r} must be a tuple of positive ints")
        if shape and self.dtype in ("str", "bytes"):
            problems.append(f"{self.dtype} variables are scalars (shape ())")
        if self.limits is not None:
            if self.dtype not in ("float64", "int64") or len(self.limits) != 2 or not self.limits[0] <= self.limits[1]:
                problems.append(f"limits {self.limits!r} must be (low, high) with low <= high on a numeric dtype")
        if self.nonfinite and self.dtype != "float64":
            problems.append("nonfinite applies to float64 only")
        if problems:
            raise VarError(f"variable {self.name!r}: " + "; ".join(problems))
        object.__setattr__(self, "shape", shape)
        object.__setattr__(self, "numpy_dtype", _NUMPY.get(self.dtype))
        if self.limits is not None:
            object.__setattr__(self, "limits", (float(self.limits[0]), float(self.limits[1])))
        object.__setattr__(self, "plain", self.dtype == "float64" and not shape and self.limits is None
                           and not self.nonfinite)
        if shape:
            n = prod(shape)
            prefix = codec.array_prefix(self.numpy_dtype.str, shape)
            object.__setattr__(self, "_prefix", prefix)
            object.__setattr__(self, "_wire_len", len(prefix) + n * self.numpy_dtype.itemsize)
            if self.dtype in _STRUCT and n <= FEW:
                object.__setattr__(self, "_numbers", struct.Struct(f"<{n}{_STRUCT[self.dtype]}").unpack_from)
        if self.kind != "blob" and self.dtype in _VTYPE:
            lo, hi = self.limits if self.limits is not None else (None, None)
            object.__setattr__(self, "wire_plan", (
                _VTYPE[self.dtype] + (0 if shape else 3), self._prefix, self._wire_len, self.numpy_dtype,
                self.nonfinite, lo, hi, self.kind == "stream", shape))

    @property
    def owner_prefix(self) -> str:
        return self.name.split(".", 1)[0]

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name, "dtype": self.dtype, "shape": list(self.shape), "unit": self.unit,
            "kind": self.kind, "limits": list(self.limits) if self.limits else None,
            "settable": self.settable, "description": self.description, "nonfinite": self.nonfinite,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Var:
        try:
            return cls(
                name=str(d["name"]), dtype=str(d["dtype"]), shape=tuple(int(n) for n in d["shape"]),
                unit=str(d.get("unit", "")), kind=str(d.get("kind", "state")),
                limits=tuple(d["limits"]) if d.get("limits") else None, settable=bool(d.get("settable", False)),
                description=str(d.get("description", "")), nonfinite=bool(d.get("nonfinite", False)),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise VarError(f"malformed variable spec {_show(d)}: {exc}") from None

    def zero(self) -> Any:
        """A valid default value (used by tools, never written implicitly)."""
        if self.shape:
            return np.zeros(self.shape, self.numpy_dtype)
        return {"float64": 0.0, "int64": 0, "bool": False, "str": "", "bytes": b""}[self.dtype]

    def validate(self, value: Any, fresh: bool = False) -> Any:
        """Return the value in canonical form (python scalar or read-only array) or raise VarError.

        fresh: a read-only array of the right dtype that nobody else holds (just decoded) is kept as is."""
        if self.shape:
            return self._validate_array(value, fresh)
        return self._validate_scalar(value)

    def encode(self, value: Any) -> tuple[Any, Any]:
        """(validate(value), its msgpack form): an array's copy for the table and its wire bytes are one copy."""
        if self.plain and type(value) is float and isfinite(value):  # the most common write, in a few steps
            return value, value
        if not self.shape:
            v = self._validate_scalar(value)
            return v, v
        if type(value) is np.ndarray and codec.native is not None and self.wire_plan is not None:
            done = codec.native.encode(self.wire_plan, value)
            if done is not None:
                return done
        if type(value) is np.ndarray and value.dtype is self.numpy_dtype and value.shape == self.shape:
            raw = value.tobytes()
            arr = self._checked(raw, 0)
        else:
            arr = self._validate_array(value)
            raw = arr.tobytes()
        return arr, codec.array_ext(self._prefix + raw)

    def receive(self, value: Any) -> Any:
        """validate() of a received value, whose arrays may still be ext payloads (code, data) (codec.decode_frame
        with arrays=False): the usual form of the spec's arrays is checked by one comparison of bytes."""
        if self.shape and type(value) is tuple:
            code, data = value
            if code == codec.ARRAY_EXT and len(data) == self._wire_len and data.startswith(self._prefix):
                return self._checked(data, len(self._prefix))
            try:
                value = codec.array_from_ext(code, data)
            except codec.FrameError as exc:
                raise self._error(value, str(exc)) from None
        return self.validate(value, fresh=True)

    def _checked(self, raw: bytes, offset: int) -> np.ndarray:
        """The read-only array of the spec over raw[offset:], once it obeys the finite and limit rules."""
        arr = np.frombuffer(raw, self.numpy_dtype, -1, offset)  # positional: keywords cost numpy 2k instructions
        if len(self.shape) > 1:
            arr = arr.reshape(self.shape)
        if self._numbers is None:
            return self._obeys_rules(arr)
        if self.limits is not None or (self.dtype == "float64" and not self.nonfinite):
            numbers = self._numbers(raw, offset)
            # a finite sum means finite terms; a sum that is not may be an overflow, so look at each
            if self.dtype == "float64" and not self.nonfinite and not isfinite(sum(numbers)) \
                    and not all(map(isfinite, numbers)):
                raise self._error(arr, "must be finite")
            if self.limits is not None and (min(numbers) < self.limits[0] or max(numbers) > self.limits[1]):
                raise self._error(arr, f"outside the limits [{self.limits[0]:g}, {self.limits[1]:g}]")
        return arr

    # --- scalars: fast paths for the common python types
    def _validate_scalar(self, value: Any) -> Any:
        t = type(value)
        dt = self.dtype
        if dt == "float64":
            if t is float or t is int or t is np.float64 or (isinstance(value, (np.floating, np.integer))):
                v = float(value)
            else:
                raise self._error(value, "dtype float64 expects a real number")
            if not self.nonfinite and not math.isfinite(v):
                raise self._error(value, "must be finite")
            self._check_limits(v, value)
            return v
        if dt == "int64":
            if t is int or isinstance(value, np.integer):
                v = int(value)
            else:
                raise self._error(value, "dtype int64 expects an integer")
            if not INT64[0] <= v <= INT64[1]:
                raise self._error(value, "out of the int64 range")
            self._check_limits(v, value)
            return v
        if dt == "bool":
            if t is bool or t is np.bool_:
                return bool(value)
            raise self._error(value, "dtype bool expects true or false")
        if dt == "str":
            if t is str:
                return value
            raise self._error(value, "dtype str expects a string")
        if t is bytes or t is bytearray or t is memoryview:
            return bytes(value)
        raise self._error(value, "dtype bytes expects bytes")

    def _validate_array(self, value: Any, fresh: bool = False) -> np.ndarray:
        if isinstance(value, np.ndarray):
            arr = value
        elif isinstance(value, (list, tuple)):
            try:
                arr = np.asarray(value)
            except ValueError:
                raise self._error(value, f"shape {self.shape} expects a regular array") from None
        else:
            raise self._error(value, f"shape {self.shape} expects an array")
        if arr.shape != self.shape:
            raise self._error(value, f"shape {arr.shape} is not the declared {self.shape}")
        k = arr.dtype.kind
        copy = not (fresh and arr.dtype == self.numpy_dtype and not arr.flags.writeable)
        if self.dtype == "float64":
            if k not in "fiu":
                raise self._error(value, "dtype float64 expects real numbers")
            if copy:
                arr = np.array(arr, dtype=np.float64)
        elif self.dtype == "int64":
            if k not in "iu":
                raise self._error(value, "dtype int64 expects integers")
            if copy:
                arr = np.array(arr, dtype=np.int64)
        else:
            if k != "b":
                raise self._error(value, "dtype bool expects true or false")
            if copy:
                arr = np.array(arr, dtype=bool)
        self._obeys_rules(arr, value)
        if copy:
            arr.flags.writeable = False
        return arr

    def _obeys_rules(self, arr: np.ndarray, shown: Any = None) -> np.ndarray:
        """arr, once it is finite (float64, unless nonfinite) and within the limits; shown: the value to quote."""
        shown = arr if shown is None else shown
        if self.dtype == "float64" and not self.nonfinite and not np.isfinite(arr).all():
            raise self._error(shown, "must be finite")
        if self.limits is not None and arr.size:
            lo, hi = self.limits
            if arr.min() < lo or arr.max() > hi:
                raise self._error(shown, f"outside the limits [{lo:g}, {hi:g}]")
        return arr

    def _check_limits(self, v: float, raw: Any) -> None:
        if self.limits is not None and not self.limits[0] <= v <= self.limits[1]:
            raise self._error(raw, f"outside the limits [{self.limits[0]:g}, {self.limits[1]:g}]")

    def _error(self, value: Any, rule: str) -> VarError:
        return VarError(f"{self.name} = {_show(value)} refused: {rule}")

