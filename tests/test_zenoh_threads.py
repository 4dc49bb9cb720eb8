"""tools/zenoh_threads.py: one variant in its own subscriber and publisher processes, on a router of the test's."""

from __future__ import annotations

import argparse
import sys
import threading
import time

import pytest

from tools.zenoh_threads import one, thread_cpu_ns


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="thread CPU from /proc")
def test_a_threads_cpu_is_read_under_its_id_and_grows_with_its_work():
    me = [k for k in thread_cpu_ns() if k.endswith(f"/{threading.get_native_id()}")]
    before = thread_cpu_ns()[me[0]]
    t_end = time.thread_time() + 0.02
    while time.thread_time() < t_end:  # 20 ms of this thread's CPU
        pass
    assert len(me) == 1 and thread_cpu_ns()[me[0]] - before >= 15_000_000


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="thread CPU from /proc")
def test_dsims_variant_counts_its_samples_on_rx_threads_alone(router):
    a = argparse.Namespace(router=router, size=200, rate=500.0, seconds=0.3, warmup=20)
    out = one(a, "both", 0)
    assert out["samples"] >= 100  # 0.3 s at 500 Hz, give or take the machine
    assert out["us_per_sample"] > 0 and out["zenoh_runtime"] == "(acc: (handover: rx), net: (handover: rx))"
    assert not any(k.startswith(("acc", "net")) for k in out["by_thread"])  # handed over: no thread of theirs ran
