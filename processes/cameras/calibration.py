"""The camera calibration file: load, validate, save (pure core: yaml + numpy + the projection model).

A calibration holds what a wanded multi-camera system delivers: per camera the image size, the pinhole
intrinsics, the distortion and the tunnel→camera pose; and the marker layout (the rigid-body definition
of the wing's markers in F_B). Every error names the file and the field, e.g.
`calibration.yaml: cameras[2].distortion.k1: expected a number, got 'abc'`.
"""

from __future__ import annotations

import json
import math
import os
import re
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from .markers import Layout
from .projection import DIST_NAMES, Camera, FoldError, Rig

FORMAT = "dsim-cameras-calibration/1"
DEFAULT_PATH = Path(__file__).with_name("calibration.yaml")
TOP_KEYS = ("format", "description", "cameras", "markers")
CAMERA_KEYS = ("name", "image_size", "fx", "fy", "cx", "cy", "distortion", "rvec", "tvec")
MARKER_KEYS = ("id", "name", "role", "station", "position")
ROLES = ("te", "reference")
_FLOATISH = re.compile(r"[-+]?\d*\.?\d*[eE][-+]?\d+")


class CalibrationError(ValueError):
    """The calibration file cannot be used; the message names the file and the field."""


@dataclass(frozen=True, eq=False)
class Calibration:
    cameras: tuple[Camera, ...]
    layout: Layout
    description: str = ""
    source: str = ""

    @cached_property
    def rig(self) -> Rig:
        return Rig(self.cameras)


class _Fields:
    """Typed access to the parsed YAML that raises CalibrationError naming the file and the field."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, where: str, problem: str) -> CalibrationError:
        return CalibrationError(f"{self.source}: {where}: {problem}")

    def mapping(self, value: Any, where: str, known: tuple[str, ...], required: tuple[str, ...]) -> dict:
        if not isinstance(value, dict):
            raise self.fail(where, f"expected a mapping, got {value!r:.60}")
        for key in value:
            if key not in known:
                raise self.fail(f"{where}.{key}" if where else str(key), f"unknown key (known: {', '.join(known)})")
        for key in required:
            if key not in value:
                raise self.fail(f"{where}.{key}" if where else str(key), "missing")
        return value

    def number(self, value: Any, where: str, positive: bool = False) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            hint = ""
            if isinstance(value, str) and _FLOATISH.fullmatch(value.strip()):
                hint = " (YAML reads an exponent without a dot as text: write e.g. 1.0e-5)"
            raise self.fail(where, f"expected a number, got {value!r:.60}{hint}")
        if not math.isfinite(value):
            raise self.fail(where, f"must be finite, got {value!r}")
        if positive and value <= 0:
            raise self.fail(where, f"must be > 0, got {value!r}")
        return float(value)

    def integer(self, value: Any, where: str, low: int) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(where, f"expected an integer, got {value!r:.60}")
        if value < low:
            raise self.fail(where, f"must be >= {low}, got {value!r}")
        return value

    def vector(self, value: Any, where: str, n: int) -> np.ndarray:
        if not isinstance(value, list) or len(value) != n:
            raise self.fail(where, f"expected a list of {n} numbers, got {value!r:.60}")
        return np.array([self.number(v, f"{where}[{i}]") for i, v in enumerate(value)])

    def text(self, value: Any, where: str) -> str:
        if not isinstance(value, str) or not value:
            raise self.fail(where, f"expected a non-empty string, got {value!r:.60}")
        return value


def _camera(f: _Fields, raw: Any, where: str) -> Camera:
    c = f.mapping(raw, where, CAMERA_KEYS, CAMERA_KEYS)
    size = c["image_size"]
    if not isinstance(size, list) or len(size) != 2:
        raise f.fail(f"{where}.image_size", f"expected [width, height] in px, got {size!r:.60}")
    w, h = (f.integer(v, f"{where}.image_size[{i}]", 1) for i, v in enumerate(size))
    fx, fy = (f.number(c[k], f"{where}.{k}", positive=True) for k in ("fx", "fy"))
    cx, cy = f.number(c["cx"], f"{where}.cx"), f.number(c["cy"], f"{where}.cy")
    if not (0 <= cx <= w and 0 <= cy <= h):
        bad = "cx" if not 0 <= cx <= w else "cy"
        raise f.fail(f"{where}.{bad}", f"the principal point ({cx:g}, {cy:g}) is outside the {w}x{h} image")
    d = f.mapping(c["distortion"], f"{where}.distortion", DIST_NAMES, DIST_NAMES)
    dist = np.array([f.number(d[k], f"{where}.distortion.{k}") for k in DIST_NAMES])
    rvec, tvec = f.vector(c["rvec"], f"{where}.rvec", 3), f.vector(c["tvec"], f"{where}.tvec", 3)
    cam = Camera(f.text(c["name"], f"{where}.name"), w, h, fx, fy, cx, cy, dist, rvec, tvec)
    try:
        cam.r_max
    except FoldError as exc:
        raise f.fail(f"{where}.distortion", str(exc)) from None
    return cam


def _layout(f: _Fields, raw: Any) -> Layout:
    if not isinstance(raw, list) or not raw:
        raise f.fail("markers", f"expected a list of markers, got {raw!r:.60}")
    names, positions, stations = [], [], []
    for i, m in enumerate(raw):
        where = f"markers[{i}]"
        m = f.mapping(m, where, MARKER_KEYS, ("id", "name", "role", "position"))
        if f.integer(m["id"], f"{where}.id", 0) != i:
            raise f.fail(f"{where}.id", f"ids must be 0, 1, 2, ... in order, got {m['id']} at position {i}")
        name = f.text(m["name"], f"{where}.name")
        if name in names:
            raise f.fail(f"{where}.name", f"{name!r} is used twice")
        role = m["role"]
        if role not in ROLES:
            raise f.fail(f"{where}.role", f"expected one of {', '.join(ROLES)}, got {role!r:.60}")
        if role == "te":
            if "station" not in m:
                raise f.fail(f"{where}.station", "missing (a TE marker names its actuator station)")
            station = f.integer(m["station"], f"{where}.station", 0)
            if station in stations:
                raise f.fail(f"{where}.station", f"station {station} has two markers")
        elif "station" in m:
            raise f.fail(f"{where}.station", "only TE markers have a station")
        else:
            station = -1
        names.append(name)
        stations.append(station)
        positions.append(f.vector(m["position"], f"{where}.position", 3))
    layout = Layout(tuple(names), np.array(positions), np.array(stations))
    te = sorted(s for s in stations if s >= 0)
    if te != list(range(len(te))):
        raise f.fail("markers", f"TE stations must be 0..{len(te) - 1} without gaps, got {te}")
    ref = layout.positions[layout.reference]
    if len(ref) < 3 or np.linalg.matrix_rank(ref[1:] - ref[0], tol=1e-3) < 2:
        raise f.fail("markers", "F_B needs at least 3 reference markers that are not collinear "
                     f"(got {len(ref)}, {ref.round(3).tolist()})")
    return layout


def loads(text: str, source: str = "<calibration>") -> Calibration:
    """Parse and validate calibration YAML text; `source` names it in errors."""
    f = _Fields(source)
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise CalibrationError(f"{source}: not valid YAML: {exc}") from None
    top = f.mapping(raw, "", TOP_KEYS, ("format", "cameras", "markers"))
    if top["format"] != FORMAT:
        raise f.fail("format", f"expected {FORMAT!r}, got {top['format']!r:.60}")
    cams = top["cameras"]
    if not isinstance(cams, list) or not cams:
        raise f.fail("cameras", f"expected a list of cameras, got {cams!r:.60}")
    cameras = tuple(_camera(f, c, f"cameras[{i}]") for i, c in enumerate(cams))
    names = [c.name for c in cameras]
    for i, name in enumerate(names):
        if name in names[:i]:
            raise f.fail(f"cameras[{i}].name", f"{name!r} is used twice")
    description = top.get("description", "")
    if not isinstance(description, str):
        raise f.fail("description", f"expected a string, got {description!r:.60}")
    return Calibration(cameras, _layout(f, top["markers"]), description, source)


def load(path: str | os.PathLike = DEFAULT_PATH) -> Calibration:
    """Read and validate a calibration file."""
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise CalibrationError(f"{path}: cannot read the calibration file: {exc.strerror or exc}") from None
    return loads(text, str(path))


def _num(x: float) -> str:
    """repr (round-trips exactly), with the dot and exponent sign that YAML 1.1 needs to read a float."""
    text = repr(float(x))
    mantissa, e, exponent = text.partition("e")
    if e and "." not in mantissa:
        mantissa += ".0"
    if e and exponent[0] not in "+-":
        exponent = "+" + exponent
    return mantissa + e + exponent


def _vec(v: np.ndarray) -> str:
    return "[" + ", ".join(_num(x) for x in v) + "]"


def dumps(cal: Calibration) -> str:
    """YAML text of a calibration (it loads back to the same numbers); comments give each camera's
    centre and optical axis in the tunnel frame."""
    out = ["# Camera calibration (processes/cameras/calibration.py): OpenCV's pinhole and Brown-Conrady model,",
           "# poses tunnel->camera X_c = R(rvec) X_T + tvec (m), pixel (0, 0) at the centre of the top-left pixel.",
           "# F_T: x along the flow, y up, z towards the cameras; the markers are given in F_B (markers.py).",
           f"format: {FORMAT}"]
    if cal.description:
        out.append(f"description: {json.dumps(cal.description, ensure_ascii=False)}")  # a YAML quoted scalar
    out.append("cameras:")
    for c in cal.cameras:
        out += [f"  # {c.name}: centre {c.centre.round(3).tolist()} m, looking along {c.axis.round(3).tolist()}",
                f"  - name: {c.name}",
                f"    image_size: [{c.width}, {c.height}]",
                f"    fx: {_num(c.fx)}", f"    fy: {_num(c.fy)}", f"    cx: {_num(c.cx)}", f"    cy: {_num(c.cy)}",
                "    distortion: {" + ", ".join(f"{k}: {_num(v)}" for k, v in zip(DIST_NAMES, c.dist)) + "}",
                f"    rvec: {_vec(c.rvec)}", f"    tvec: {_vec(c.tvec)}"]
    out.append("markers:  # the rigid-body definition in F_B (m), jig shape")
    lay = cal.layout
    for i, (name, pos, st) in enumerate(zip(lay.names, lay.positions, lay.stations)):
        role = f"role: te, station: {st}" if st >= 0 else "role: reference"
        out.append(f"  - {{id: {i}, name: {name}, {role}, position: {_vec(pos)}}}")
    return "\n".join(out) + "\n"


def save(cal: Calibration, path: str | os.PathLike) -> None:
    Path(path).write_text(dumps(cal))
