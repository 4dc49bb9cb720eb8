#!/usr/bin/env python3
"""Calibrate the cameras' extrinsics from a wand sequence (bundle adjustment, processes/vision/calibrate.py).

    python tools/calibrate_cameras.py --wand wand.npz [--calibration FILE] [-o FILE] [--json]
    python tools/calibrate_cameras.py --simulate [--frames 600] [--noise-px 0.05] [--perturb-mm 5]
                                      [--perturb-deg 1] [--save-wand FILE] [-o FILE] [--json]

--wand: a recorded sequence, an .npz with `centroids` (frames, cameras, markers, 2) px, labelled by wand
marker, NaN where not seen, and `wand_m` (markers,) the markers' positions along the wand in m; optional
`ground_centroids` (cameras, points, 2) and `ground_m` (points, 3) place the tunnel frame, otherwise the
held camera keeps its pose from --calibration.

--simulate: the wand waved through the wing's volume and imaged by --calibration's cameras (taken as the
truth) with centroid noise, the ground reference the wing at alpha = 0 in its jig shape; the start is the
truth with every camera moved by --perturb-mm and turned by --perturb-deg; the report adds the
recovered poses' errors against the truth and the wand markers' reconstruction error.

Prints a summary, or with --json one JSON report, on stdout; progress goes to stderr. -o writes the
calibration with the new cameras (the marker layout as in --calibration).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from processes.cameras.calibration import DEFAULT_PATH, CalibrationError, load, save  # noqa: E402
from processes.vision.calibrate import (WandError, calibrate, intersect_wand, load_wand, perturb,  # noqa: E402
                                        pose_errors, save_wand, simulate_wand)


def _pose_summary(cameras, truth) -> dict:
    centre, angle = pose_errors(cameras, truth)
    return {"centre_mm": centre.tolist(), "angle_deg": angle.tolist(),
            "max_centre_mm": float(centre.max()), "max_angle_deg": float(angle.max())}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--wand", type=Path, help="a recorded wand sequence (.npz)")
    src.add_argument("--simulate", action="store_true", help="simulate a wand sequence and recover the poses")
    ap.add_argument("--calibration", type=Path, default=DEFAULT_PATH, help="the starting calibration")
    ap.add_argument("-o", "--output", type=Path, help="write the new calibration here")
    ap.add_argument("--json", action="store_true", help="print one JSON report")
    ap.add_argument("--init", choices=("calibration", "essential"), default="calibration",
                    help="start from the calibration's poses or from essential matrices")
    ap.add_argument("--refine-intrinsics", action="store_true", help="also refine fx, fy, cx, cy, k1, k2")
    ap.add_argument("--hold", type=int, default=0, help="the camera whose pose fixes the gauge")
    ap.add_argument("--outlier-px", type=float, default=2.0, help="centroids further off are dropped")
    sim = ap.add_argument_group("--simulate")
    sim.add_argument("--frames", type=int, default=600)
    sim.add_argument("--noise-px", type=float, default=0.05, help="rms centroid noise per coordinate")
    sim.add_argument("--perturb-mm", type=float, default=5.0)
    sim.add_argument("--perturb-deg", type=float, default=1.0)
    sim.add_argument("--seed", type=int, default=1)
    sim.add_argument("--save-wand", type=Path, help="also write the simulated sequence (.npz)")
    args = ap.parse_args(argv)

    def say(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    try:
        cal = load(args.calibration)
        if not 0 <= args.hold < len(cal.cameras):
            ap.error(f"--hold {args.hold}: the calibration has cameras 0..{len(cal.cameras) - 1}")
        out: dict = {"calibration": str(args.calibration)}
        if args.simulate:
            say(f"simulating {args.frames} wand frames at {args.noise_px:g} px noise")
            wand, truth_pts = simulate_wand(cal, args.frames, noise_px=args.noise_px, seed=args.seed)
            if args.save_wand:
                save_wand(wand, args.save_wand)
                say(f"wrote {args.save_wand}")
            start = perturb(cal.cameras, args.perturb_mm, args.perturb_deg, seed=args.seed + 1)
            out.update(mode="simulate", noise_px=args.noise_px, perturb_mm=args.perturb_mm,
                       perturb_deg=args.perturb_deg, start_pose_error=_pose_summary(start, cal.cameras))
        else:
            wand = load_wand(args.wand, len(cal.cameras))
            start, truth_pts = cal.cameras, None
            out.update(mode="wand", wand=str(args.wand))
        say(f"bundle adjustment: {wand.uv.shape[0]} frames, {len(cal.cameras)} cameras, "
            f"{wand.uv.shape[2]}-marker wand of {1e3 * wand.length_m:g} mm, start from {args.init}")
        t0 = time.perf_counter()
        cameras, report = calibrate(start, wand, hold=args.hold, init=args.init,
                                    refine_intrinsics=args.refine_intrinsics, outlier_px=args.outlier_px)
        say(f"done in {time.perf_counter() - t0:.2f} s ({report.nfev} evaluations)")
    except (CalibrationError, WandError) as exc:
        print(f"calibrate_cameras: error: {exc}", file=sys.stderr)
        return 2
    out.update(report.as_dict())
    if truth_pts is not None:
        out["pose_error"] = _pose_summary(cameras, cal.cameras)
        pts, _ = intersect_wand(cameras, wand.uv)
        err = 1e3 * np.linalg.norm(pts - truth_pts, axis=-1)
        out["marker_error_mm"] = {"mean": float(np.nanmean(err)), "max": float(np.nanmax(err))}
    if args.output:
        what = "simulated wand" if args.simulate else f"wand {args.wand.name}"
        desc = (f"Wand calibration ({what}, {report.frames} frames): reprojection RMS {report.rms_px:.3f} px, "
                f"mean 3-D error {report.mean_3d_error_mm:.3f} mm; {report.gauge}.")
        save(replace(cal, cameras=cameras, description=desc), args.output)
        out["output"] = str(args.output)
        say(f"wrote {args.output}")
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        w = report.wand_error_mm
        print(f"reprojection RMS {report.rms_px:.4f} px (per camera "
              f"{', '.join(f'{r:.4f}' for r in report.camera_rms_px)}), {report.outliers} outliers dropped")
        print(f"mean 3-D error {report.mean_3d_error_mm:.4f} mm; wand length error {w['mean']:+.4f} "
              f"± {w['std']:.4f} mm (max |{w['max_abs']:.4f}|) over {w['frames']} frames")
        print(f"gauge: {report.gauge}" + ("" if report.ground_rms_mm is None
                                          else f" (ground fit RMS {report.ground_rms_mm:.4f} mm)"))
        if "pose_error" in out:
            p = out["pose_error"]
            print(f"pose error vs truth: centre <= {p['max_centre_mm']:.4f} mm, rotation <= "
                  f"{p['max_angle_deg']:.5f} deg; marker error {out['marker_error_mm']['mean']:.4f} mm mean")
    return 0


if __name__ == "__main__":
    sys.exit(main())
