"""The test matrix (paper Table I, DESIGN §4): the experiment's phases as data, loaded from YAML.

    name: quick
    settle_s: 0.8          # after the table and the shape are there: the flow settles
    average_s: 1.5         # the balance running average (the paper: 40 s)
    phases:
      - baseline: {psi: {from: -18, to: 10, step: 2}}     # the jig sweep (table angles)
      - misalignment: {alpha0_theory: -6.246}             # Algorithm 2 on that sweep
      - wandering: {samples: 60, seed: 1}                 # pseudo-random inputs (fraction / bounds)
      - optimisation: {CLt: 0.65, samples: 15}            # Algorithm 1

Every phase may override settle_s and average_s. An optional `zero: {every: 20, settle_s: 2,
average_s: 20}` takes wind-off zeros of the balance (its drift) before the first sample and then every
`every` samples. `load_matrix` checks everything and names the phase and key of any mistake.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

KINDS = ("baseline", "misalignment", "wandering", "optimisation")


@dataclass(frozen=True)
class Phase:
    kind: str
    settle_s: float
    average_s: float
    psi: tuple[float, ...] = ()  # baseline: table angles (deg)
    samples: int = 0  # wandering, optimisation
    seed: int = 0  # wandering: the pseudo-random sequence
    fraction: float = 1.0  # wandering: reduced bounds, a fraction of the box about its middle
    bounds: tuple[tuple[float, float], ...] | None = None  # wandering: explicit (lo, hi) per input
    CLt: float | None = None  # optimisation: the target lift coefficient
    alpha0_theory: float = -6.246  # misalignment: the wing's zero-lift alpha from theory (deg)

    @property
    def measures(self) -> int:
        """Samples this phase measures."""
        return len(self.psi) if self.kind == "baseline" else self.samples


@dataclass(frozen=True)
class Zero:
    """Wind-off zeros of the balance: one before the first sample, then one every `every` samples."""
    every: int
    settle_s: float = 2.0  # after the wind is off (and again after it is back on)
    average_s: float = 20.0  # the zero's average


@dataclass(frozen=True)
class Matrix:
    name: str
    phases: tuple[Phase, ...]
    source: dict[str, Any] = field(repr=False, compare=False)
    zero: Zero | None = None

    @property
    def samples(self) -> int:
        return sum(p.measures for p in self.phases)


class MatrixError(ValueError):
    pass


def _number(where: str, key: str, value: Any, lo: float, hi: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not lo <= value <= hi:
        raise MatrixError(f"{where}: {key} = {value!r} must be a number in [{lo:g}, {hi:g}]")
    return float(value)


def _integer(where: str, key: str, value: Any, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise MatrixError(f"{where}: {key} = {value!r} must be an integer in [{lo}, {hi}]")
    return value


def _psi(where: str, spec: Any) -> tuple[float, ...]:
    if isinstance(spec, dict):
        unknown = set(spec) - {"from", "to", "step"}
        if unknown or len(spec) != 3:
            raise MatrixError(f"{where}: psi needs from, to, step (got {sorted(spec)})")
        a, b = _number(where, "psi.from", spec["from"], -20, 20), _number(where, "psi.to", spec["to"], -20, 20)
        step = _number(where, "psi.step", spec["step"], 0.01, 40)
        values = np.arange(a, b + 0.5 * step, step) if b >= a else np.arange(a, b - 0.5 * step, -step)
        return tuple(round(float(v), 6) for v in values)
    if isinstance(spec, list) and spec:
        return tuple(_number(where, "psi[]", v, -20, 20) for v in spec)
    raise MatrixError(f"{where}: psi must be {{from, to, step}} or a non-empty list of angles (got {spec!r})")


def parse_matrix(data: Any, name: str = "matrix") -> Matrix:
    """A Matrix from the YAML's data; MatrixError names the phase and key that is wrong."""
    if not isinstance(data, dict):
        raise MatrixError(f"{name}: the matrix must be a mapping with phases (got {type(data).__name__})")
    unknown = set(data) - {"name", "settle_s", "average_s", "zero", "phases"}
    if unknown:
        raise MatrixError(f"{name}: unknown keys {sorted(unknown)} (known: name, settle_s, average_s, zero, phases)")
    settle = _number(name, "settle_s", data.get("settle_s", 1.0), 0.0, 600.0)
    average = _number(name, "average_s", data.get("average_s", 2.0), 0.01, 600.0)
    raw = data.get("phases")
    if not isinstance(raw, list) or not raw:
        raise MatrixError(f"{name}: phases must be a non-empty list")
    phases = []
    for i, entry in enumerate(raw):
        where = f"{name}: phase {i + 1}"
        if not (isinstance(entry, dict) and len(entry) == 1 and next(iter(entry)) in KINDS):
            raise MatrixError(f"{where}: each phase is one of {', '.join(KINDS)} with its settings (got {entry!r})")
        kind, opts = next(iter(entry.items()))
        opts = {} if opts is None else opts
        if not isinstance(opts, dict):
            raise MatrixError(f"{where} ({kind}): settings must be a mapping (got {opts!r})")
        allowed = {"settle_s", "average_s", *{
            "baseline": ("psi",), "misalignment": ("alpha0_theory",),
            "wandering": ("samples", "seed", "fraction", "bounds"), "optimisation": ("CLt", "samples")}[kind]}
        if set(opts) - allowed:
            raise MatrixError(f"{where} ({kind}): unknown keys {sorted(set(opts) - allowed)} "
                              f"(known: {', '.join(sorted(allowed))})")
        kw: dict[str, Any] = {
            "settle_s": _number(where, "settle_s", opts.get("settle_s", settle), 0.0, 600.0),
            "average_s": _number(where, "average_s", opts.get("average_s", average), 0.01, 600.0)}
        if kind == "baseline":
            kw["psi"] = _psi(where, opts.get("psi"))
        elif kind == "misalignment":
            kw["alpha0_theory"] = _number(where, "alpha0_theory", opts.get("alpha0_theory", -6.246), -20, 5)
        elif kind == "wandering":
            kw["samples"] = _integer(where, "samples", opts.get("samples"), 1, 100000)
            kw["seed"] = _integer(where, "seed", opts.get("seed", 0), 0, 2**31)
            kw["fraction"] = _number(where, "fraction", opts.get("fraction", 1.0), 0.01, 1.0)
            if opts.get("bounds") is not None:
                b = opts["bounds"]
                if not (isinstance(b, list) and all(isinstance(r, list) and len(r) == 2 for r in b)):
                    raise MatrixError(f"{where}: bounds must be a list of [lo, hi] per input (got {b!r})")
                kw["bounds"] = tuple((_number(where, "bounds", lo, -100, 100), _number(where, "bounds", hi, -100, 100))
                                     for lo, hi in b)
        else:
            kw["CLt"] = _number(where, "CLt", opts.get("CLt"), -0.5, 1.5)
            kw["samples"] = _integer(where, "samples", opts.get("samples"), 1, 100000)
        phases.append(Phase(kind, **kw))
    kinds = [p.kind for p in phases]
    if "misalignment" in kinds and "baseline" not in kinds[:kinds.index("misalignment")]:
        raise MatrixError(f"{name}: misalignment estimates eps from a baseline sweep, so a baseline must come first")
    return Matrix(str(data.get("name", name)), tuple(phases), data, _zero(name, data.get("zero")))


def _zero(name: str, opts: Any) -> Zero | None:
    if opts is None:
        return None
    where = f"{name}: zero"
    if not isinstance(opts, dict) or "every" not in opts or set(opts) - {"every", "settle_s", "average_s"}:
        raise MatrixError(f"{where}: must be a mapping with every (samples between zeros) and optionally "
                          f"settle_s, average_s (got {opts!r})")
    return Zero(_integer(where, "every", opts["every"], 1, 100000),
                _number(where, "settle_s", opts.get("settle_s", 2.0), 0.0, 600.0),
                _number(where, "average_s", opts.get("average_s", 20.0), 0.01, 600.0))


def load_matrix(path: str | Path) -> Matrix:
    """Read and check a test matrix file."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise MatrixError(f"cannot read the test matrix {path}: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise MatrixError(f"{path}: not valid YAML: {exc}") from None
    return parse_matrix(data, str(path))
