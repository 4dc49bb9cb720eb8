"""The vision reconstruction core (processes/vision: triangulate, labelling, body_frame, reconstruct) on the
cameras twin: exactness, accuracy under noise, dropouts, outliers, F_B on the turntable, labelling, garbage."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from processes.cameras.calibration import Calibration, load
from processes.cameras.markers import PIVOT_X_M, Layout, rotation, tunnel_positions
from processes.cameras.projection import undistort
from processes.cameras.sim import CameraTwin
from processes.vision.body_frame import BodyFrame, to_body
from processes.vision.reconstruct import Reconstructor
from processes.vision.triangulate import Triangulator, solve3

CAL = load()
LAYOUT = CAL.layout
DT = 1 / 250
EXACT_MM = 1e-6  # 1e-9 m


def twin(**kw) -> CameraTwin:
    return CameraTwin(CAL, **{"noise_px": 0.0, "dropout": 0.0, **kw})


def shape(rng: np.random.Generator, limit: float = 10.0) -> np.ndarray:
    return rng.uniform(-limit, limit, 12)


def run(rec: Reconstructor, frames, t0: float = 0.0) -> list:
    return [rec.frame(c, t0 + k * DT) for k, c in enumerate(frames)]


# --- triangulation

def test_dlt_is_exact_on_noiseless_views_and_refinement_keeps_it():
    rig, rng = CAL.rig, np.random.default_rng(0)
    tri = Triangulator(rig.R, rig.t, rig.f, np.zeros((len(LAYOUT), 3)))
    tw = twin()
    for alpha in (-15.0, 0.0, 15.0):
        z = shape(rng)
        uv = tw.ideal(z, alpha)
        xy = np.stack([undistort(cam, uv[i]) for i, cam in enumerate(rig.cameras)])
        w = np.isfinite(xy[..., 0]) * 1.0
        xy = np.nan_to_num(xy)
        truth = tw.points(z, alpha)
        X = tri.dlt(xy, w)
        np.testing.assert_allclose(X, truth, rtol=0, atol=1e-9)
        assert tri.residuals(X, xy, w).max() < 1e-6
        np.testing.assert_allclose(tri.refine(X, xy, w, iterations=2), truth, rtol=0, atol=1e-9)


def test_solve3_is_cramers_rule_for_every_matrix_at_once():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(50, 3, 3)) + 3 * np.eye(3)
    b = rng.normal(size=(50, 3))
    np.testing.assert_allclose(solve3(A.reshape(50, 9), 3, b), np.linalg.solve(A, b[..., None])[..., 0],
                               rtol=1e-10, atol=1e-12)
    M = np.zeros((50, 4, 4))
    M[:, :3, :3] = A
    np.testing.assert_allclose(solve3(M.reshape(50, 16), 4, b), solve3(A.reshape(50, 9), 3, b), rtol=1e-14)


def test_gauss_newton_lowers_every_markers_reprojection_error():
    rig, rng = CAL.rig, np.random.default_rng(2)
    tri = Triangulator(rig.R, rig.t, rig.f, np.zeros((len(LAYOUT), 3)))
    tw = twin(noise_px=0.3, seed=2)
    for _ in range(20):
        uv = tw.frame(shape(rng), rng.uniform(-15, 15), 0.0)
        xy = np.stack([undistort(cam, uv[i]) for i, cam in enumerate(rig.cameras)])
        w = np.isfinite(xy[..., 0]) * 1.0
        xy = np.nan_to_num(xy)
        X = tri.dlt(xy, w)
        before = (tri.residuals(X, xy, w) ** 2).sum(axis=0)
        after = (tri.residuals(tri.refine(X, xy, w), xy, w) ** 2).sum(axis=0)
        assert (after <= before * (1 + 1e-9)).all()


# --- accuracy

def test_z_under_0p1_px_noise_is_within_0p3_mm_rms():
    rng = np.random.default_rng(3)
    tw = CameraTwin(CAL, noise_px=0.1, dropout=0.005, seed=3)
    rec = Reconstructor(CAL)
    run(rec, [tw.frame(np.zeros(12), 0.0, k * DT) for k in range(250)])  # the rig at rest in its jig shape
    err, valid = [], []
    for alpha in (-15.0, -7.5, 0.0, 7.5, 15.0):
        for _ in range(4):
            z = shape(rng)
            for k in range(60):
                r = rec.frame(tw.frame(z, alpha, k * DT), 1.0 + k * DT)
                err.append(np.where(r.valid, r.z - z, np.nan))
                valid.append(r.valid)
    assert np.mean(valid) > 0.999
    rms = float(np.sqrt(np.nanmean(np.square(err))))
    assert rms <= 0.3, f"rms z error {rms:.3f} mm"


def test_z_is_the_te_marker_displacement_along_z_b_from_the_zero():
    tw, rec = twin(), Reconstructor(CAL)
    z = np.zeros(12)
    z[3] = 5.0  # +z: TE down, the twin moves the marker along +z_B
    r = rec.frame(tw.ideal(z, 8.0), 0.0)
    assert r.valid.all() and r.reason == ""
    np.testing.assert_allclose(r.z, z, rtol=0, atol=EXACT_MM)
    np.testing.assert_allclose(r.markers_B[LAYOUT.te, 2], z, rtol=0, atol=EXACT_MM)
    np.testing.assert_allclose(r.markers_B[LAYOUT.reference], 1e3 * LAYOUT.positions[LAYOUT.reference],
                               rtol=0, atol=EXACT_MM)
    np.testing.assert_allclose(rec.zero_from([tw.ideal(np.zeros(12), 8.0)] * 3), 0.0, atol=EXACT_MM)
    rec.set_zero(np.full(12, 1.5))
    np.testing.assert_allclose(rec.frame(tw.ideal(z, 8.0), DT).z, z - 1.5, rtol=0, atol=EXACT_MM)
    with pytest.raises(ValueError):
        rec.set_zero(np.zeros(11))


def test_zeroing_averages_noisy_jig_frames():
    tw, rec = CameraTwin(CAL, noise_px=0.1, seed=4), Reconstructor(CAL)
    rec.set_zero(np.full(12, 3.0))
    zero = rec.zero_from(tw.frame(np.zeros(12), -5.0, k * DT) for k in range(300))
    assert np.abs(zero).max() < 0.2
    np.testing.assert_allclose(rec.zero, zero)
    with pytest.raises(ValueError, match="never measured"):
        rec.zero_from([np.full((5, 15, 2), np.nan)])


# --- dropouts and outliers

def test_a_camera_that_drops_out_leaves_the_others_working():
    tw, rec, rng = twin(), Reconstructor(CAL), np.random.default_rng(5)
    for cam in range(5):
        z = shape(rng)
        c = tw.ideal(z, 6.0)
        c[cam] = np.nan
        r = rec.frame(c, cam * DT)
        assert r.valid.all(), r.reason
        assert (r.views == 4).all()
        np.testing.assert_allclose(r.z, z, rtol=0, atol=EXACT_MM)


def test_a_marker_seen_by_one_camera_is_invalid_and_its_last_value_held_with_its_age():
    tw, rec = twin(), Reconstructor(CAL)
    z1 = np.linspace(-5.0, 5.0, 12)
    r1 = rec.frame(tw.ideal(z1, 0.0), 10.0)
    assert r1.valid.all() and (r1.age_s == 0).all()
    z2 = z1 + 2.0
    c = tw.ideal(z2, 0.0)
    c[1:, 5] = np.nan  # marker 5 (station 5) only in camera 0
    for k in (1, 2, 3):
        r = rec.frame(c, 10.0 + k * DT)
        assert not r.valid[5] and r.views[5] == 1 and np.isnan(r.markers_B[5]).all()
        assert r.z[5] == pytest.approx(z1[5], abs=EXACT_MM)  # held
        assert r.age_s[5] == pytest.approx(k * DT)
        others = np.arange(12) != 5
        assert r.valid[others].all() and (r.age_s[others] == 0).all()
        np.testing.assert_allclose(r.z[others], z2[others], rtol=0, atol=EXACT_MM)


def test_a_station_never_measured_is_nan_with_infinite_age():
    c = twin().ideal(np.zeros(12), 0.0)
    c[1:, 0] = np.nan
    r = Reconstructor(CAL).frame(c, 0.0)
    assert np.isnan(r.z[0]) and r.age_s[0] == np.inf and not r.valid[0] and r.valid[1:].all()


def test_an_outlier_ray_is_rejected_by_residual_gating():
    tw, rec = twin(), Reconstructor(CAL)
    z = np.full(12, 3.0)
    c = tw.ideal(z, -10.0)
    c[2, 7] += [20.0, 0.0]  # one view of marker 7 moved 20 px
    r = rec.frame(c, 0.0)
    assert r.valid.all() and r.views[7] == 4 and r.residual_px[7] < 1e-6
    np.testing.assert_allclose(r.z, z, rtol=0, atol=EXACT_MM)


def test_an_outlier_among_two_views_invalidates_the_marker():
    c = twin().ideal(np.zeros(12), 0.0)
    c[2:, 4] = np.nan
    c[1, 4] += [0.0, 20.0]
    r = Reconstructor(CAL).frame(c, 0.0)
    assert not r.valid[4] and r.valid[np.arange(12) != 4].all()


def test_a_label_swapped_in_one_camera_is_rejected_by_residual_gating():
    tw, rec = twin(), Reconstructor(CAL)
    z = np.linspace(10.0, -10.0, 12)
    c = tw.ideal(z, 12.0)
    c[3, [2, 3]] = c[3, [3, 2]]
    r = rec.frame(c, 0.0)
    assert r.valid.all() and r.views[2] == r.views[3] == 4
    np.testing.assert_allclose(r.z, z, rtol=0, atol=EXACT_MM)


def test_a_label_swapped_in_every_camera_is_rejected_by_the_layout_gate():
    c = twin().ideal(np.zeros(12), 0.0)
    c[:, [2, 3]] = c[:, [3, 2]]  # consistent in all views: triangulates well, in the wrong place
    r = Reconstructor(CAL).frame(c, 0.0)
    assert not r.valid[2] and not r.valid[3] and r.valid[[0, 1, 4, 5, 6, 7, 8, 9, 10, 11]].all()


def test_without_a_reference_marker_nothing_is_valid_and_all_is_held():
    tw, rec = twin(), Reconstructor(CAL)
    rec.frame(tw.ideal(np.ones(12), 0.0), 0.0)
    c = tw.ideal(np.full(12, 4.0), 0.0)
    c[1:, 13] = np.nan
    r = rec.frame(c, DT)
    assert not r.valid.any() and "ref1" in r.reason
    np.testing.assert_allclose(r.z, 1.0, atol=EXACT_MM)
    np.testing.assert_allclose(r.age_s, DT)


# --- F_B on the turntable

@pytest.mark.parametrize("alpha", [-15.0, -7.0, 0.0, 4.0, 15.0])
def test_f_b_follows_the_wing_turned_by_the_turntable(alpha):
    tw, rec = twin(), Reconstructor(CAL)
    r = rec.frame(tw.ideal(np.zeros(12), alpha), 0.0)
    R = rotation(alpha)
    np.testing.assert_allclose(r.R, R, rtol=0, atol=1e-9)
    pivot = np.array([PIVOT_X_M, 0.0, 0.0])
    np.testing.assert_allclose(r.t_mm, 1e3 * (pivot - R @ pivot), rtol=0, atol=EXACT_MM)
    assert r.fb_residual_mm < 1e-4  # its closed form loses digits (body_frame.py)
    ref = 1e3 * tunnel_positions(LAYOUT.positions[LAYOUT.reference], alpha)
    body = BodyFrame(1e3 * LAYOUT.positions[LAYOUT.reference])
    Rk, tk, rms = body.kabsch(ref)
    np.testing.assert_allclose(Rk, R, rtol=0, atol=1e-12)
    np.testing.assert_allclose(to_body(ref, Rk, tk), 1e3 * LAYOUT.positions[LAYOUT.reference], atol=1e-9)
    assert rms < 1e-9


def test_f_b_under_noise_matches_the_turntable_angle():
    rng = np.random.default_rng(6)
    tw, rec = CameraTwin(CAL, noise_px=0.1, seed=6), Reconstructor(CAL)
    for k in range(600):
        alpha = rng.uniform(-15.0, 15.0)
        r = rec.frame(tw.frame(np.zeros(12), alpha, k * DT), k * DT)
        assert r.fb_residual_mm < 0.5
        error = Rotation.from_matrix(rotation(alpha).T @ r.R).as_rotvec()
        assert abs(error[1]) < 3e-3  # the yaw of this frame: ~0.1 mm over the 0.2 m between reference markers
        if k >= 400:  # the mounting tilt is the mean of 100 fits by now
            assert np.hypot(error[0], error[2]) < 3e-4


def test_the_turntable_model_learns_a_mounting_tilt_and_keeps_the_yaw_of_each_frame():
    rng = np.random.default_rng(7)
    ref_B = 1e3 * LAYOUT.positions[LAYOUT.reference]
    mount = rotation(0.0)
    tilt = np.radians(2.0)
    mount = np.array([[1, 0, 0], [0, np.cos(tilt), -np.sin(tilt)], [0, np.sin(tilt), np.cos(tilt)]]) @ mount
    body = BodyFrame(ref_B, tilt_frames=50, tilt_every=3)
    per_frame = BodyFrame(ref_B, tilt_frames=1, tilt_every=1)
    for k in range(200):
        R_true = rotation(rng.uniform(-20, 20)) @ mount
        t_true = rng.normal(0, 50, 3)
        ref_T = ref_B @ R_true.T + t_true
        R, t, rms = body.fit(ref_T)
        np.testing.assert_allclose(R, R_true, atol=1e-9)
        np.testing.assert_allclose(t, t_true, atol=1e-6)
        assert rms < 1e-4
        np.testing.assert_allclose(per_frame.fit(ref_T)[0], body.kabsch(ref_T)[0], atol=1e-12)


def test_the_turntable_model_averages_the_tilt_noise_of_the_reference_markers():
    rng = np.random.default_rng(8)
    ref_B = 1e3 * LAYOUT.positions[LAYOUT.reference]
    model, plain = BodyFrame(ref_B), BodyFrame(ref_B, tilt_frames=1, tilt_every=1)
    tip = np.array([285.0, 1725.0, 0.0])  # the last TE marker, where a tilt error shows most
    e_model, e_plain = [], []
    for k in range(2000):
        R_true = rotation(rng.uniform(-15, 15))
        ref_T = ref_B @ R_true.T + rng.normal(0.0, 0.1, (3, 3))
        for fit, out in ((model, e_model), (plain, e_plain)):
            R, t, _ = fit.fit(ref_T)
            out.append(to_body(tip @ R_true.T, R, t)[2])
    assert np.std(e_model[500:]) < 0.5 * np.std(e_plain[500:])


# --- labelling

def test_bootstrap_labels_shuffled_blobs_at_any_alpha_and_shape():
    rng = np.random.default_rng(9)
    for alpha in (-20.0, -12.0, -3.0, 0.0, 9.0, 20.0):
        z, seed = shape(rng, 12.0), int(rng.integers(1 << 30))
        labelled = CameraTwin(CAL, noise_px=0.05, seed=seed).frame(z, alpha, 0.0)
        blobs = CameraTwin(CAL, noise_px=0.05, seed=seed, labelled=False).frame(z, alpha, 0.0)
        r = Reconstructor(CAL, labelled=False).frame(blobs, 0.0)
        assert r.valid.all(), (alpha, r.reason)
        seen = np.isfinite(labelled[..., 0])
        assert ((r.labels >= 0) == seen).all()
        cam, marker = np.nonzero(seen)
        np.testing.assert_array_equal(blobs[cam, r.labels[cam, marker]], labelled[cam, marker])
        assert np.abs(r.z - z).max() < 3.0  # one frame: F_B from a single fit, its tilt not averaged yet


def test_tracking_follows_a_moving_wing_blob_by_blob():
    n = 600
    t = np.arange(n) * DT
    alpha = 12.0 * np.sin(2 * np.pi * 0.5 * t)  # a fast sweep: up to 38 deg/s
    z = 8.0 * np.sin(2 * np.pi * (2.0 * t[:, None] - np.arange(12) / 12))
    tw = CameraTwin(CAL, noise_px=0.05, dropout=0.01, seed=10, labelled=False)
    rec = Reconstructor(CAL, labelled=False)
    err = []
    for k in range(n):
        c = tw.frame(z[k], alpha[k], t[k])
        r = rec.frame(c, t[k])
        assert r.valid.all(), (k, r.reason)
        seen = r.labels >= 0
        assert (seen.sum(axis=1) == np.isfinite(c[..., 0]).sum(axis=1)).all()  # every blob has its marker
        cam, marker = np.nonzero(seen)
        ideal = tw.ideal(z[k], alpha[k])
        assert np.abs(c[cam, r.labels[cam, marker]] - ideal[cam, marker]).max() < 0.5  # ...the right one
        err.append(r.z - z[k])
    assert np.sqrt(np.mean(np.square(err))) < 0.3


def test_tracking_starts_over_when_the_wing_is_lost():
    tw = twin(labelled=False)
    rec = Reconstructor(CAL, labelled=False, lost_frames=5)
    assert rec.frame(tw.frame(np.zeros(12), 0.0, 0.0), 0.0).valid.all()
    run(rec, [np.full((5, 15, 2), np.nan)] * 6, DT)
    z = np.full(12, -6.0)
    r = rec.frame(tw.frame(z, 14.0, 1.0), 1.0)  # far from the last prediction: a new bootstrap
    assert r.valid.all(), r.reason
    np.testing.assert_allclose(r.z, z, atol=EXACT_MM)


def test_labelled_input_with_a_layout_in_another_order():
    perm = np.random.default_rng(11).permutation(len(LAYOUT))
    layout = Layout(tuple(LAYOUT.names[i] for i in perm), LAYOUT.positions[perm], LAYOUT.stations[perm])
    cal = Calibration(CAL.cameras, layout)
    z = np.linspace(-9.0, 9.0, 12)
    for labelled in (True, False):
        c = CameraTwin(cal, noise_px=0.0, dropout=0.0, labelled=labelled).frame(z, 5.0, 0.0)
        r = Reconstructor(cal, labelled=labelled).frame(c, 0.0)
        assert r.valid.all(), r.reason
        np.testing.assert_allclose(r.z, z, atol=EXACT_MM)
        np.testing.assert_allclose(r.markers_B[layout.te, 2], z, atol=EXACT_MM)
        if labelled:
            np.testing.assert_array_equal(r.labels, np.broadcast_to(np.arange(15), (5, 15)))


# --- garbage

GARBAGE = [None, "abc", [], 3.0, np.zeros(0), np.zeros((5, 15, 3)), np.zeros((4, 15, 2)), np.zeros((5, 15)),
           np.full((5, 15, 2), np.nan), np.full((5, 15, 2), np.inf), np.full((5, 15, 2), -np.inf),
           np.full((5, 15, 2), 1e300), np.full((5, 15, 2), -1e300), np.full((5, 15, 2), "x"),
           np.zeros((5, 15, 2), complex), np.empty((5, 15, 2), object), [[[1, 2]] * 15] * 4,
           np.random.default_rng(12).uniform(-1e6, 1e6, (5, 15, 2)), np.zeros((5, 15, 2))]


@pytest.mark.parametrize("labelled", [True, False])
def test_garbage_frames_never_raise_and_leave_held_values_alone(labelled):
    tw = twin(labelled=labelled)
    rec = Reconstructor(CAL, labelled=labelled)
    z = np.full(12, 2.0)
    assert rec.frame(tw.frame(z, 0.0, 0.0), 0.0).valid.all()
    for k, g in enumerate(GARBAGE, start=1):
        r = rec.frame(g, k * DT)
        assert not r.valid.any() and r.reason, repr(g)[:40]
        assert r.z.shape == (12,) and r.markers_B.shape == (15, 3) and r.labels.shape == (5, 15)
        np.testing.assert_allclose(r.z, 2.0, atol=EXACT_MM)
        assert r.age_s == pytest.approx(np.full(12, k * DT))
    for t in (float("nan"), "soon", None):
        r = rec.frame(tw.frame(z, 0.0, 0.0), t)
        assert not r.valid.any() and "time" in r.reason
    assert rec.frame(tw.frame(z, 0.0, 0.0), 1.0).valid.all()


def test_garbage_entries_in_a_good_frame_count_as_unseen():
    tw = twin()
    c = tw.ideal(np.zeros(12), 0.0)
    c[0, 1] = [np.inf, 5.0]
    c[1, 1] = [1e300, 1e300]
    c[2, 1] = [-3000.0, 100.0]  # outside the image
    r = Reconstructor(CAL).frame(c, 0.0)
    assert r.valid.all() and r.views[1] == 2 and r.labels[0, 1] == -1


# --- the core stays off the bus

def test_the_core_imports_neither_zenoh_nor_dsim():
    core = ("triangulate", "labelling", "body_frame", "reconstruct")
    for name in core:
        tree = ast.parse((Path(__file__).parents[1] / "processes" / "vision" / f"{name}.py").read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                mods = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                mods = [("." * node.level) + (node.module or "")]
            else:
                continue
            for mod in mods:
                assert mod.split(".")[0] not in ("zenoh", "dsim"), (name, mod)
                assert not mod.startswith(".") or mod.lstrip(".") in core, (name, mod)
                assert not mod.startswith("processes.") or mod.startswith("processes.cameras."), (name, mod)
