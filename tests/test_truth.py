"""Ground truth (`truth.*`) stays inside the simulation: only sim drivers read or write it."""

from __future__ import annotations

import importlib
import re
import subprocess
import sys

import pytest

from tests.conftest import ROOT

PROCESSES = ROOT / "processes"
# a call that reads or writes a named variable with a literal truth.* name
ACCESS = re.compile(r"""\.(value|read|take|wait|wait_change|write)\(\s*f?["']truth\.""")


def process_modules() -> list[str]:
    return sorted({".".join(p.relative_to(ROOT).parts[:-1]) for p in PROCESSES.glob("*/__init__.py")})


def test_truth_is_touched_only_in_sim_driver_modules():
    offenders = []
    for path in PROCESSES.rglob("*.py"):
        for n, line in enumerate(path.read_text().splitlines(), 1):
            if ACCESS.search(line) and path.name != "sim.py":
                offenders.append(f"{path.relative_to(ROOT)}:{n}: {line.strip()}")
    assert not offenders, "truth.* used outside a sim driver:\n" + "\n".join(offenders)


@pytest.mark.parametrize("module", process_modules())
def test_no_driver_but_sim_declares_truth(module):
    cls = getattr(importlib.import_module(module), "PROCESS", None)
    if cls is None:
        pytest.skip(f"{module} is not a process")
    cls.check_truth()
    hidden = [k for k in cls.params if "true" in k.split("_")]
    assert set(hidden) <= set(cls.sim_params), f"{module}: {hidden} are truths: list them in sim_params"
    assert not set(cls.sim_params) & set(cls.public_params(cls.params))
    for driver in cls.drivers:
        if driver == "sim":
            continue
        assert not [v for v in cls.variables("p", cls.params, driver) if v.name.startswith("truth.")]
        assert not [p for p in cls.input_patterns(driver) if p.startswith("truth.")]


def test_pure_cores_import_neither_zenoh_nor_dsim():
    """The house rule: algorithm cores are plain numpy/scipy; only process and driver modules see the bus."""
    cores = [p for p in PROCESSES.rglob("*.py")
             if p.name not in ("__init__.py", "process.py", "sim.py") and "demo" not in p.parts]
    names = [".".join(p.relative_to(ROOT).with_suffix("").parts) for p in cores]
    code = ("import sys\n" + "".join(f"import {n}\n" for n in names)
            + "bad = [m for m in ('zenoh', 'dsim') if m in sys.modules]\nprint(bad)\nsys.exit(bool(bad))\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
