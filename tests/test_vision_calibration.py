"""Wand calibration (bundle adjustment) of the camera extrinsics, the wand file, the CLI, and the jig zero."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from processes.cameras.calibration import load
from processes.vision.calibrate import (Wand, WandError, calibrate, intersect_rays, jig_zero, load_wand, perturb,
                                        place_frame, pose_errors, save_wand, simulate_wand)
from tools.calibrate_cameras import main as calibrate_cameras

CAL = load()
TRUE = CAL.cameras


@pytest.fixture(scope="module")
def wand() -> Wand:
    return simulate_wand(CAL, 250, noise_px=0.05, seed=3)[0]


def test_recovers_perturbed_extrinsics(wand):
    start = perturb(TRUE, 5.0, 1.0, seed=4)
    assert pose_errors(start, TRUE)[0].min() == pytest.approx(5.0)
    cams, rep = calibrate(start, wand)
    centre_mm, angle_deg = pose_errors(cams, TRUE)
    assert centre_mm.max() < 0.5 and angle_deg.max() < 0.05
    assert rep.mean_3d_error_mm < 0.1  # the paper's wanding: 0.25 mm
    assert abs(rep.wand_error_mm["mean"]) < 0.02 and rep.wand_error_mm["std"] < 0.1
    assert 0.04 < rep.rms_px < 0.06  # the 0.05 px noise, less the fitted dof
    assert rep.outliers == 0 and rep.frames >= 240 and rep.ground_rms_mm < 0.05


def test_essential_matrix_start_needs_no_prior_poses(wand):
    """Only camera 0's pose is kept from a start whose other poses are far off (30 cm, 20 deg)."""
    start = (TRUE[0],) + perturb(TRUE[1:], 300.0, 20.0, seed=5)
    cams, _ = calibrate(start, wand, init="essential")
    centre_mm, angle_deg = pose_errors(cams, TRUE)
    assert centre_mm.max() < 0.5 and angle_deg.max() < 0.05


def test_without_ground_the_held_camera_fixes_the_frame(wand):
    start = (TRUE[0],) + perturb(TRUE[1:], 5.0, 1.0, seed=6)
    cams, rep = calibrate(start, replace(wand, ground_uv=None, ground_m=None), hold=0)
    assert "cam0 held" in rep.gauge and rep.ground_rms_mm is None
    np.testing.assert_array_equal(cams[0].tvec, TRUE[0].tvec)
    centre_mm, angle_deg = pose_errors(cams, TRUE)
    assert centre_mm.max() < 0.5 and angle_deg.max() < 0.05


def test_outlier_centroids_are_dropped(wand):
    rng = np.random.default_rng(1)
    bad = rng.random(wand.uv.shape[:3]) < 0.01
    uv = wand.uv.copy()
    uv[bad] += 25.0
    cams, rep = calibrate(perturb(TRUE, 5.0, 1.0, seed=4), replace(wand, uv=uv))
    assert rep.outliers == np.isfinite(uv[bad]).all(axis=-1).sum()
    centre_mm, angle_deg = pose_errors(cams, TRUE)
    assert centre_mm.max() < 0.5 and angle_deg.max() < 0.05


def test_refined_intrinsics_take_up_a_focal_length_error(wand):
    """With intrinsics fixed, a 1% focal length error moves the camera along its axis; refined, it is found."""
    start = list(perturb(TRUE, 2.0, 0.3, seed=7))
    start[2] = replace(start[2], fx=start[2].fx + 20.0, fy=start[2].fy + 20.0, cx=start[2].cx + 3.0)
    fixed, rep_fixed = calibrate(start, wand)
    refined, rep = calibrate(start, wand, refine_intrinsics=True)
    assert rep_fixed.camera_rms_px[2] > 0.1 and pose_errors(fixed, TRUE)[0][2] > 10.0
    assert rep.camera_rms_px[2] < 0.06 and pose_errors(refined, TRUE)[0].max() < 0.5
    assert abs(refined[2].fx - TRUE[2].fx) < 0.5 and abs(refined[2].cx - TRUE[2].cx) < 0.5


def test_triangulate_and_place_frame_are_exact_without_noise():
    pts = np.array([[0.0, 0.2, 0.0], [0.3, 0.9, 0.1], [0.1, 1.6, -0.1], [0.25, 0.5, 0.05]])
    uv, seen = CAL.rig.project(pts)
    X, dist = intersect_rays(TRUE, np.where(seen[..., None], uv, np.nan))
    np.testing.assert_allclose(X, pts, atol=1e-9)
    assert np.nanmax(dist) < 1e-9
    moved = perturb(TRUE, 0.0, 0.0, seed=0)  # the same poses, rebuilt
    shifted, rms = place_frame(moved, uv, pts + [0.01, 0.0, 0.0])  # the tunnel frame 1 cm away
    assert rms < 1e-9
    np.testing.assert_allclose([c.centre - t.centre for c, t in zip(shifted, TRUE)], [[0.01, 0.0, 0.0]] * 5,
                               atol=1e-9)


# --- wand files

def test_wand_file_round_trip(tmp_path, wand):
    path = tmp_path / "wand"  # no suffix: saved where asked
    save_wand(wand, path)
    back = load_wand(path, len(TRUE))
    np.testing.assert_array_equal(back.uv, wand.uv)
    np.testing.assert_array_equal(back.offsets_m, wand.offsets_m)
    np.testing.assert_array_equal(back.ground_m, wand.ground_m)


@pytest.mark.parametrize("arrays, message", [
    ({"wand_m": np.array([0.0, 0.5])}, "centroids: missing"),
    ({"centroids": np.zeros((10, 5, 2, 2))}, "wand_m: missing"),
    ({"centroids": np.zeros((10, 4, 2, 2)), "wand_m": np.array([0.0, 0.5])}, "5 cameras"),
    ({"centroids": np.zeros((10, 5, 4, 2)), "wand_m": np.array([0.0, 0.1, 0.2, 0.5])}, "2 or 3 marker"),
    ({"centroids": np.zeros((10, 5, 2, 2)), "wand_m": np.array([0.5, 0.0])}, "increasing"),
    ({"centroids": np.zeros((10, 5, 2)), "wand_m": np.array([0.0, 0.5])}, "centroids: expected 4-d"),
    ({"centroids": np.array(["a"] * 40).reshape(1, 5, 4, 2), "wand_m": np.array([0.0, 0.5])}, "expected 4-d"),
    ({"centroids": np.full((10, 5, 2, 2), np.inf), "wand_m": np.array([0.0, 0.5])}, "infinite"),
    ({"centroids": np.zeros((10, 5, 2, 2)), "wand_m": np.array([0.0, 0.5]), "ground_m": np.zeros((3, 3))},
     "come together"),
])
def test_bad_wand_file_refused_with_a_clear_message(tmp_path, arrays, message):
    path = tmp_path / "bad.npz"
    np.savez(path, **arrays)
    with pytest.raises(WandError, match=message) as exc:
        load_wand(path, len(TRUE))
    assert str(path) in str(exc.value)


def test_unreadable_wand_file(tmp_path):
    path = tmp_path / "wand.npz"
    path.write_bytes(b"not a zip")
    with pytest.raises(WandError, match="not a readable .npz"):
        load_wand(path, 5)
    with pytest.raises(WandError, match="not a readable .npz wand file.*No such file"):
        load_wand(tmp_path / "missing.npz", 5)
    with open(path, "wb") as f:
        np.save(f, np.zeros((10, 5, 2, 2)))
    with pytest.raises(WandError, match="a single .npy array"):
        load_wand(path, 5)
    np.savez(path, centroids=np.array([{}], dtype=object), wand_m=np.array([0.0, 0.5]))
    with pytest.raises(WandError, match="centroids: cannot be read.*allow_pickle"):
        load_wand(path, 5)


def test_too_few_frames_for_a_camera(wand):
    uv = wand.uv.copy()
    uv[10:, 3] = np.nan  # cam3 sees the wand in 10 frames only
    with pytest.raises(WandError, match=r"cam3 \(10\)"):
        calibrate(TRUE, replace(wand, uv=uv))


# --- the tool

def test_cli_simulate_writes_a_loadable_calibration(tmp_path, capsys):
    out = tmp_path / "cal.yaml"
    assert calibrate_cameras(["--simulate", "--frames", "150", "--json", "-o", str(out),
                              "--save-wand", str(tmp_path / "w.npz")]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["pose_error"]["max_centre_mm"] < 0.5 and report["pose_error"]["max_angle_deg"] < 0.05
    assert report["mean_3d_error_mm"] < 0.25 and report["marker_error_mm"]["mean"] < 0.25
    cal = load(out)
    assert pose_errors(cal.cameras, TRUE)[0].max() < 0.5
    np.testing.assert_array_equal(cal.layout.positions, CAL.layout.positions)
    # the recorded-file path on the saved sequence, starting from the new calibration
    assert calibrate_cameras(["--wand", str(tmp_path / "w.npz"), "--calibration", str(out)]) == 0
    assert "mean 3-D error" in capsys.readouterr().out


def test_cli_bad_wand_file_exits_2(tmp_path, capsys):
    path = tmp_path / "w.npz"
    np.savez(path, centroids=np.zeros((3, 5, 2, 2)))
    assert calibrate_cameras(["--wand", str(path)]) == 2
    err = capsys.readouterr().err
    assert "error:" in err and "wand_m: missing" in err


# --- jig zero

def test_jig_zero_mean_and_spread():
    rng = np.random.default_rng(2)
    true = np.linspace(-0.3, 0.3, 12)
    z = true + 0.05 * rng.standard_normal((400, 12))
    z[::7, 3] = np.nan  # station 3 not reconstructed in some frames
    zero, std = jig_zero(z)
    np.testing.assert_allclose(zero, true, atol=0.05 * 4 / np.sqrt(340))
    np.testing.assert_allclose(std, 0.05, rtol=0.15)
    positions = np.zeros((400, 12, 3))
    positions[..., 2] = z
    np.testing.assert_array_equal(jig_zero(positions)[0], zero)


def test_jig_zero_refuses_stations_without_data():
    z = np.zeros((5, 12))
    z[1:, 4] = np.nan
    with pytest.raises(ValueError, match="station.* 4 have fewer than 2 valid frames"):
        jig_zero(z)
    with pytest.raises(ValueError, match="expected"):
        jig_zero(np.zeros(12))
