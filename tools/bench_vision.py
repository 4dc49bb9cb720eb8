#!/usr/bin/env python3
"""Benchmark the vision reconstruction core (processes/vision): time per frame and accuracy of z.

    python tools/bench_vision.py --json [--frames 2000] [--seed 1]

- Time of `Reconstructor.frame` (5 views, 15 markers) on a moving wing imaged by the cameras twin with the
  cameras process's defaults (noise, dropouts, vibration): labelled rows as the sim emits them, and
  unlabelled blobs tracked; p50 and p99 over --frames frames, in a tight loop and paced at 250 Hz with
  time.sleep between frames. Paced is the honest figure: caches are cold after each sleep, as in the
  vision process. The unlabelled run's first frame (the bootstrap search) is reported on its own.
- RMS error of z against the truth at 0.1 px centroid noise, over several alpha in ±15° and random shapes
  within ±10 mm, after 250 jig-shape frames at alpha 0 (the rig at rest when the process starts). The same
  centroids are also triangulated pairwise with OpenCV's cv2.triangulatePoints (every camera pair,
  averaged) as an independent reference, with the same F_B fit; variants with Gauss–Newton refinement and
  with the per-frame F_B fit (tilt_frames = 1) are reported too.

Prints one JSON object on stdout (indented without --json); progress goes to stderr.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from processes.cameras.calibration import Calibration, load  # noqa: E402
from processes.cameras.projection import undistort  # noqa: E402
from processes.cameras.sim import CameraTwin  # noqa: E402
from processes.vision.body_frame import BodyFrame, to_body  # noqa: E402
from processes.vision.reconstruct import Reconstructor  # noqa: E402

RATE_HZ = 250.0
TARGETS = {"p50_ms": 0.5, "p99_ms": 2.0, "rms_z_mm": 0.3, "process_cpu_pct": 25.0, "process_hz": 245.0}
SIM = {"noise_px": 0.05, "dropout": 0.005, "vibration_mm": 0.05}  # processes/cameras/process.py defaults
NOISE_PX = 0.1
WARMUP = 250
ALPHAS = (-15.0, -7.5, 0.0, 7.5, 15.0)


def say(msg: str) -> None:
    print(f"[bench_vision] {msg}", file=sys.stderr, flush=True)


def motion(n: int) -> tuple[np.ndarray, np.ndarray]:
    """A moving wing, one row per 250 Hz frame: alpha (n,) sweeping ±12° and z (n, 12) travelling waves
    of ±8 mm."""
    t = np.arange(n) / RATE_HZ
    alpha = 12.0 * np.sin(2 * np.pi * 0.1 * t)
    z = 8.0 * np.sin(2 * np.pi * (0.5 * t[:, None] - np.arange(12) / 12.0))
    return alpha, z


def sim_frames(cal: Calibration, n: int, labelled: bool, seed: int) -> list[np.ndarray]:
    twin = CameraTwin(cal, labelled=labelled, seed=seed, **SIM)
    alpha, z = motion(n)
    return [twin.frame(z[k], float(alpha[k]), k / RATE_HZ) for k in range(n)]


def percentiles(dt_s: list[float]) -> dict[str, float]:
    ms = 1e3 * np.asarray(dt_s)
    return {"p50": round(float(np.percentile(ms, 50)), 4), "p99": round(float(np.percentile(ms, 99)), 4),
            "max": round(float(ms.max()), 4)}


def run(cal: Calibration, frames: list[np.ndarray], labelled: bool, paced: bool) -> tuple[list[float], float]:
    """Times of frame() on each frame after the first, and the first frame's time."""
    rec = Reconstructor(cal, labelled=labelled)
    times = []
    start = time.perf_counter()
    for k, c in enumerate(frames):
        if paced:
            delay = start + k / RATE_HZ - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
        t0 = time.perf_counter()
        rec.frame(c, k / RATE_HZ)
        times.append(time.perf_counter() - t0)
    return times[1:], times[0]


def timing(cal: Calibration, n: int, seed: int) -> dict:
    out = {}
    for labelled in (True, False):
        name = "labelled" if labelled else "unlabelled"
        frames = sim_frames(cal, n, labelled, seed)
        entry = {}
        for paced in (False, True):
            mode = "paced_250hz" if paced else "tight"
            say(f"timing {name}, {mode}: {n} frames")
            times, first = run(cal, frames, labelled, paced)
            entry[mode] = percentiles(times)
            if not labelled:
                entry[mode]["bootstrap_ms"] = round(1e3 * first, 3)
        out[name] = entry
    return out


def pairwise_cv2(cal: Calibration, centroids: np.ndarray) -> np.ndarray:
    """Markers (m, 3) triangulated by cv2.triangulatePoints for every camera pair that sees them, averaged;
    NaN where no pair does."""
    xy = np.stack([undistort(cam, centroids[i]) for i, cam in enumerate(cal.cameras)])  # NaN stays NaN
    P = [np.hstack([cam.R, cam.tvec[:, None]]) for cam in cal.cameras]
    total, count = np.zeros((xy.shape[1], 3)), np.zeros(xy.shape[1])
    for i, j in itertools.combinations(range(len(P)), 2):
        both = np.isfinite(xy[i, :, 0]) & np.isfinite(xy[j, :, 0])
        if both.any():
            Xh = cv2.triangulatePoints(P[i], P[j], xy[i, both].T.copy(), xy[j, both].T.copy())
            total[both] += (Xh[:3] / Xh[3]).T
            count[both] += 1
    with np.errstate(invalid="ignore"):
        return total / count[:, None]


def accuracy(cal: Calibration, seed: int, frames_per_case: int) -> dict:
    rng = np.random.default_rng(seed)
    twin = CameraTwin(cal, noise_px=NOISE_PX, dropout=SIM["dropout"], seed=seed)
    cases = [(a, rng.uniform(-10.0, 10.0, 12)) for a in ALPHAS for _ in range(8)]
    truth = [(0.0, np.zeros(12))] * WARMUP + [case for case in cases for _ in range(frames_per_case)]
    variants = {"rms_z_mm": {}, "rms_z_mm_refined": {"refine": True},
                "rms_z_mm_per_frame_fb": {"tilt_frames": 1, "tilt_every": 1}}
    recs = {k: Reconstructor(cal, **kw) for k, kw in variants.items()}
    lay = cal.layout
    body = BodyFrame(1e3 * lay.positions[lay.reference])
    err = {k: [] for k in [*variants, "rms_z_mm_opencv_pairwise"]}
    valid, t_core, t_cv2 = [], [], []
    say(f"accuracy at {NOISE_PX} px: {len(truth) - WARMUP} frames after {WARMUP} jig frames")
    for k, (alpha, z) in enumerate(truth):
        c = twin.frame(z, alpha, k / RATE_HZ)
        for name, rec in recs.items():
            t0 = time.perf_counter()
            r = rec.frame(c, k / RATE_HZ)
            if name == "rms_z_mm":
                t_core.append(time.perf_counter() - t0)
                if k >= WARMUP:
                    valid.append(r.valid)
            if k >= WARMUP:
                err[name].append(np.where(r.valid, r.z - z, np.nan))
        t0 = time.perf_counter()
        X = pairwise_cv2(cal, c)
        ref = 1e3 * X[lay.reference]
        if np.isfinite(ref).all():
            R, t, _ = body.fit(ref)
            zc = to_body(1e3 * X[lay.te], R, t)[:, 2]
        else:
            zc = np.full(12, np.nan)
        t_cv2.append(time.perf_counter() - t0)
        if k >= WARMUP:
            err["rms_z_mm_opencv_pairwise"].append(zc - z)
    out = {"noise_px": NOISE_PX, "frames": len(truth) - WARMUP, "warmup_jig_frames": WARMUP,
           "alphas_deg": list(ALPHAS), "valid_fraction": round(float(np.mean(valid)), 5)}
    for name, e in err.items():
        out[name] = round(float(np.sqrt(np.nanmean(np.square(e)))), 4)
    out["max_abs_z_err_mm"] = round(float(np.nanmax(np.abs(err["rms_z_mm"]))), 4)
    out["tight_loop_ms_p50"] = {"core": round(1e3 * float(np.median(t_core)), 4),
                                "opencv_pairwise": round(1e3 * float(np.median(t_cv2)), 4)}
    return out


def process_cpu_250hz(seconds: float = 10.0) -> dict:
    """The vision process fed by the cameras twin under `dsim up`: its rate and share of a core."""
    from tools.bench_rig import measure

    with tempfile.TemporaryDirectory() as tmp:
        hosts = Path(tmp) / "hosts.yaml"
        hosts.write_text(yaml.safe_dump({"session": "benchvision", "zenoh": {"multicast": False}, "hosts": {
            "localhost": {"address": "127.0.0.1", "router": "tcp/127.0.0.1:7447", "processes": {
                "cameras": {"module": "processes.cameras"}, "vision": {"module": "processes.vision"}}}}}))
        r = measure(hosts, seconds=seconds, warmup=3.0, say=lambda *a: print(*a, file=sys.stderr, flush=True))
    v = r["processes"]["vision"]
    return {"achieved_hz": v["achieved_hz"], "cpu_pct": v["cpu_pct"], "step_p99_us": v["step_p99_us"],
            "last_error": v["last_error"]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=2000, help="frames per timing run (>= 2000 for a stable p99)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", action="store_true", help="one line of JSON (default: indented)")
    args = ap.parse_args()
    cal = load()
    report = {"machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "numpy": np.__version__,
                          "opencv": cv2.__version__},
              "views": len(cal.cameras), "markers": len(cal.layout), "frames": args.frames,
              "time_ms": timing(cal, args.frames, args.seed),
              "accuracy": accuracy(cal, args.seed, 50),
              "process_cpu": process_cpu_250hz(),
              "targets": TARGETS}
    paced = report["time_ms"]["labelled"]["paced_250hz"]
    paced_unlabelled = report["time_ms"]["unlabelled"]["paced_250hz"]
    ok = {"p50_ms": paced["p50"] <= TARGETS["p50_ms"], "p99_ms": paced["p99"] <= TARGETS["p99_ms"],
          "rms_z_mm": report["accuracy"]["rms_z_mm"] <= TARGETS["rms_z_mm"],
          "unlabelled_p50_ms": paced_unlabelled["p50"] <= TARGETS["p50_ms"],
          "unlabelled_p99_ms": paced_unlabelled["p99"] <= TARGETS["p99_ms"],
          "process_cpu_pct": report["process_cpu"]["cpu_pct"] <= TARGETS["process_cpu_pct"],
          "process_hz": report["process_cpu"]["achieved_hz"] >= TARGETS["process_hz"]}
    report["pass"] = {**ok, "all": all(ok.values())}
    print(json.dumps(report, indent=None if args.json else 1))
    return 0 if report["pass"]["all"] else 1


if __name__ == "__main__":
    sys.exit(main())
