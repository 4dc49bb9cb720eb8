"""The README keeps what the issues ask of it: a quick start of exactly two commands, the second the one CI
runs, and the wire format a plain zenoh subscriber decodes frames by."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def section(title: str) -> str:
    """The README's `## title` section, up to the next `## ` heading."""
    text = (ROOT / "README.md").read_text()
    m = re.search(rf"^## {re.escape(title)}\n(.*?)(?=^## )", text, re.S | re.M)
    assert m, f"README has no section '## {title}'"
    return m.group(1)


def test_the_quick_start_is_two_commands_and_ci_runs_the_second():
    blocks = re.findall(r"```sh\n(.*?)```", section("Quick start"), re.S)
    assert blocks, "the quick start has no sh block"
    commands = [line.split("#")[0].strip() for line in blocks[0].splitlines() if line.split("#")[0].strip()]
    assert commands == ["./run main", "./run test"]
    assert re.search(r"^exec \./run test$", (ROOT / ".ci" / "run").read_text(), re.M)


def test_the_wire_format_names_the_keys_and_the_frame_layout():
    wire = section("Wire format")
    assert "`dsim/<session>/`" in wire and "`frame/<process>`" in wire
    assert "[version=1, process: str, incarnation: int, frame_seq: int, t_ns: int, flags: int, entries: [...]]" in wire
