"""The cameras twin: lens model, marker kinematics, coverage, noise and dropouts, calibration file, process."""

from __future__ import annotations

import re
import time
from pathlib import Path

import numpy as np
import pytest

from dsim import Bus, Var
from dsim.config import ConfigError, load as load_hosts
from processes.cameras import PROCESS as Cameras
from processes.cameras.calibration import DEFAULT_PATH, Calibration, CalibrationError, dumps, load, loads
from processes.cameras.markers import (PIVOT_X_M, Vibration, bending_mode, body_positions, default_layout, rotation,
                                       tunnel_positions)
from processes.cameras.projection import Camera, Rig, look_at, project_cv, rays, undistort
from processes.cameras.sim import CameraTwin
from processes.wing.geometry import CHORD_M, SPAN_M, actuator_y
from tests.conftest import peer, wait_for, write_hosts

CAL = load()
ALPHAS = np.linspace(-20.0, 20.0, 41)
SHAPES = [np.zeros(12), np.full(12, 10.0), np.full(12, -10.0), np.linspace(-10.0, 10.0, 12)]


def wing_points(rng, n: int) -> np.ndarray:
    """Random points in the volume the wing sweeps (tunnel frame)."""
    return np.column_stack([rng.uniform(-0.1, 0.4, n), rng.uniform(0.0, SPAN_M, n), rng.uniform(-0.12, 0.12, n)])


# --- the lens model

def test_numpy_projection_agrees_with_opencv():
    pts = wing_points(np.random.default_rng(0), 500)
    uv, seen = CAL.rig.project(pts)
    assert seen.all()
    for i, cam in enumerate(CAL.cameras):
        np.testing.assert_allclose(uv[i], project_cv(cam, pts), rtol=0, atol=1e-8)


def test_undistorted_back_projected_rays_pass_through_the_points():
    rng = np.random.default_rng(1)
    for cam in CAL.cameras:
        # points on the wing and points whose image lies near the corners, where the distortion is largest
        corners = np.array([[5.0, 5.0], [2042.0, 8.0], [10.0, 2040.0], [2040.0, 2041.0]])
        xy = undistort(cam, corners)
        far = (np.column_stack([xy, np.ones(4)]) * 2.5) @ cam.R + cam.centre
        pts = np.vstack([wing_points(rng, 200), far])
        origin, d = rays(cam, project_cv(cam, pts))
        miss = np.linalg.norm(np.cross(pts - origin, d), axis=1)
        assert miss.max() < 1e-6, (cam.name, miss.max())
        np.testing.assert_allclose(project_cv(cam, far), corners, atol=1e-6)


def test_look_at_aims_the_optical_axis_with_the_tunnel_up_towards_the_image_top():
    cam = Camera("c", 2048, 2048, 2000.0, 2000.0, 1024.0, 1024.0, np.zeros(5),
                 *look_at([0.5, 1.2, 2.5], [0.15, 0.9, 0.0], roll_deg=0.0))
    target, above, downstream = [0.15, 0.9, 0.0], [0.15, 1.0, 0.0], [0.25, 0.9, 0.0]
    uv = project_cv(cam, np.array([target, above, downstream]))
    np.testing.assert_allclose(uv[0], [1024.0, 1024.0], atol=1e-9)
    assert uv[1, 1] < uv[0, 1] - 50  # up is up in the image
    assert uv[2, 0] > uv[0, 0] + 50  # seen from the pressure side, downstream (+x) is to the right


def test_a_point_behind_the_camera_or_beyond_the_fold_of_the_lens_model_is_not_imaged():
    strong = Camera("c", 2048, 2048, 2180.0, 2180.0, 1024.0, 1024.0, [-0.3, 0.0, 0.0, 0.0, 0.0],
                    np.zeros(3), np.zeros(3))  # camera frame = tunnel frame
    rig = Rig([strong])
    beyond = np.array([[1.6, 0.0, 1.0]])  # undistorted radius 1.6, past the fold of 1 - 0.3 r²
    uv, seen = rig.project(np.vstack([beyond, [[0.0, 0.0, -1.0]], [[0.1, 0.1, 1.0]]]))
    assert 0 <= uv[0, 0, 0] < 2048 and 0 <= uv[0, 0, 1] < 2048  # the polynomial alone would put it in the image
    assert seen.tolist() == [[False, False, True]]


# --- marker kinematics

def test_the_layout_is_the_wing_geometry_and_the_committed_file_holds_it():
    lay = default_layout()
    assert lay.names[:12] == tuple(f"te{i}" for i in range(12)) and len(lay) == 15
    np.testing.assert_allclose(lay.positions[lay.te, 1], actuator_y())
    np.testing.assert_allclose(lay.positions[lay.te, 0], 0.95 * CHORD_M)
    np.testing.assert_allclose(lay.positions[lay.reference], [[0.05, 0.03, 0], [0.25, 0.03, 0], [0.05, 0.20, 0]])
    assert CAL.layout.names == lay.names
    np.testing.assert_array_equal(CAL.layout.positions, lay.positions)
    np.testing.assert_array_equal(CAL.layout.stations, lay.stations)


def test_alpha_turns_the_wing_about_the_vertical_axis_through_the_pivot():
    body = default_layout().positions
    np.testing.assert_array_equal(tunnel_positions(body, 0.0), body)  # at alpha = 0, F_B = F_T
    for alpha in (-20.0, 7.5, 20.0):
        t = tunnel_positions(body, alpha)
        np.testing.assert_allclose(t[:, 1], body[:, 1])  # the span stays vertical
        np.testing.assert_allclose(np.linalg.norm(t[:, None] - t[None], axis=-1),
                                   np.linalg.norm(body[:, None] - body[None], axis=-1), atol=1e-12)
        np.testing.assert_allclose(tunnel_positions(np.array([[PIVOT_X_M, 0.5, 0.0]]), alpha), [[PIVOT_X_M, 0.5, 0]],
                                   atol=1e-15)
    # a positive alpha turns the trailing edge towards +z_T (the pressure side, the cameras)
    te = tunnel_positions(np.array([[CHORD_M, 0.5, 0.0]]), 10.0)[0]
    np.testing.assert_allclose(te, [PIVOT_X_M + 0.75 * CHORD_M * np.cos(np.radians(10)), 0.5,
                                    0.75 * CHORD_M * np.sin(np.radians(10))])
    np.testing.assert_allclose(rotation(10.0) @ rotation(-10.0), np.eye(3), atol=1e-15)


def test_a_te_displacement_moves_its_marker_along_z_b_only():
    lay = default_layout()
    z = np.zeros(12)
    z[4] = 5.0
    for alpha in (0.0, 15.0):
        moved = tunnel_positions(body_positions(lay, z), alpha) - tunnel_positions(body_positions(lay, 0 * z), alpha)
        expect = np.zeros((15, 3))
        expect[4] = 5e-3 * rotation(alpha)[:, 2]
        np.testing.assert_allclose(moved, expect, atol=1e-15)
    refs = body_positions(lay, np.full(12, 10.0))[lay.reference]
    np.testing.assert_array_equal(refs, lay.positions[lay.reference])  # F_B's markers never move


def test_vibration_is_a_bending_mode_with_the_set_rms():
    vib = Vibration(0.5e-3, 8.0, seed=3)
    tip = np.array([vib.tip(k / 250.0) for k in range(250 * 120)])
    assert 0.4e-3 < tip.std() < 0.6e-3
    f = np.fft.rfftfreq(len(tip), 1 / 250.0)[np.argmax(np.abs(np.fft.rfft(tip)))]
    assert 7.0 < f < 9.0
    assert bending_mode(np.array([0.0, 0.2, SPAN_M])).round(4).tolist() == [0.0, 0.0123, 1.0]
    assert Vibration(0.0, 8.0, seed=3).tip(1.0) == 0.0


# --- the committed rig

def test_every_marker_is_seen_by_at_least_three_cameras_over_the_alpha_range():
    twin = CameraTwin(CAL)
    for alpha in ALPHAS:
        for z in SHAPES:
            _, seen = twin.seen(twin.points(z, alpha), alpha)
            assert seen.sum(axis=0).min() >= 3, (alpha, z, seen.sum(axis=0))


def test_the_cameras_stand_on_the_pressure_side_spread_along_the_span():
    centres = CAL.rig.centres
    markers = CameraTwin(CAL).points(np.zeros(12), 0.0)
    distance = np.linalg.norm(centres[:, None] - markers[None], axis=-1)
    assert 1.5 <= distance.min() and distance.max() <= 3.0
    assert (centres[:, 2] > 1.5).all()  # pressure side, outside the jet
    assert np.ptp(centres[:, 1]) > 1.0 and np.ptp(centres[:, 0]) > 1.0  # spread in height and along the flow
    for cam in CAL.cameras:
        assert cam.axis @ (markers.mean(axis=0) - cam.centre) > 0.95 * np.linalg.norm(markers.mean(0) - cam.centre)
        assert abs(cam.fx / cam.fy - 1) < 1e-3 and cam.dist[0] < 0 < cam.dist[1] and abs(cam.dist[0]) < 0.2


def test_markers_facing_away_from_the_cameras_are_not_reported():
    twin = CameraTwin(CAL, noise_px=0.0, dropout=0.0)
    assert np.isnan(twin.frame(np.zeros(12), 180.0, 0.0)).all()  # the LEDs face away from every camera
    narrow = CameraTwin(CAL, led_half_angle_deg=30.0)
    assert np.isnan(narrow.ideal(np.zeros(12), 20.0)).any() and not np.isnan(twin.ideal(np.zeros(12), 20.0)).any()


# --- what the twin emits

def test_centroid_noise_and_dropout_rate_are_as_set():
    twin = CameraTwin(CAL, noise_px=0.05, dropout=0.01, seed=7)
    z, alpha = np.linspace(-6.0, 6.0, 12), 4.0
    ideal = twin.ideal(z, alpha)
    frames = np.array([twin.frame(z, alpha, k / 250.0) for k in range(2000)])
    err = frames - ideal
    seen = ~np.isnan(frames[..., 0])
    assert 0.0085 < 1 - seen.mean() < 0.0115  # 150 000 draws: ±15% is > 4 sigma
    e = err[seen]
    assert abs(e.mean()) < 0.002 and 0.048 < e.std() < 0.052
    u = err[:, 0, 0, 0]
    both = ~np.isnan(u[1:]) & ~np.isnan(u[:-1])
    assert abs(np.corrcoef(u[1:][both], u[:-1][both])[0, 1]) < 0.1  # white
    again = CameraTwin(CAL, noise_px=0.05, dropout=0.01, seed=7)
    np.testing.assert_array_equal(again.frame(z, alpha, 0.0), frames[0])  # seeded


def test_unlabelled_blobs_are_each_cameras_blobs_in_a_random_order():
    z = np.linspace(-6.0, 6.0, 12)
    labelled = CameraTwin(CAL, dropout=0.1, seed=5, labelled=True).frame(z, 3.0, 0.0)
    shuffled = CameraTwin(CAL, dropout=0.1, seed=5, labelled=False).frame(z, 3.0, 0.0)
    for lab, shu in zip(labelled, shuffled):
        n = int((~np.isnan(lab[:, 0])).sum())
        assert not np.isnan(shu[:n]).any() and np.isnan(shu[n:]).all()
        assert sorted(map(tuple, shu[:n])) == sorted(map(tuple, lab[~np.isnan(lab[:, 0])]))
    assert not np.array_equal(np.nan_to_num(labelled), np.nan_to_num(shuffled))


def test_a_frame_takes_well_under_a_millisecond():
    twin = CameraTwin(CAL, vibration_mm=0.05)
    z = np.linspace(-6.0, 6.0, 12)
    times = []
    for k in range(300):
        t = time.perf_counter()
        twin.frame(z, 5.0, k / 250.0)
        times.append(time.perf_counter() - t)
    assert np.median(times) < 1e-3, np.median(times)  # hot: ~0.1-0.15 ms; at 250 Hz (cold caches) ~0.35 ms


# --- the calibration file

def test_the_calibration_round_trips_and_the_committed_file_is_in_canonical_form():
    text = DEFAULT_PATH.read_text()
    assert dumps(CAL) == text
    again = loads(dumps(CAL))
    for a, b in zip(again.cameras, CAL.cameras):
        for k in ("name", "width", "height", "fx", "fy", "cx", "cy", "dist", "rvec", "tvec"):
            np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
    assert len(CAL.cameras) == 5 and all((c.width, c.height) == (2048, 2048) for c in CAL.cameras)
    small = Camera("c", 8, 8, 1.0, 1.0, 4.0, 4.0, [1e-5, 0, 0, 0, 0], [0, 0, 0], [0, 0, 1])
    assert "k1: 1.0e-05," in dumps(Calibration((small,), CAL.layout))  # YAML 1.1 reads 1e-05 as text


BAD = [  # (text edit of the committed file, field named in the error, words of the problem)
    (("fx: 2178.4", "fx: abc"), "cameras[0].fx", "expected a number"),
    (("fy: 2184.2", "fy: -2184.2"), "cameras[1].fy", "must be > 0"),
    (("cx: 1023.1", "cx: 3000.0"), "cameras[2].cx", "outside the 2048x2048 image"),
    (("k1: -0.079,", "k1: -0.6,"), "cameras[3].distortion", "folds back"),
    (("p2: 0.00019", "p2: 1e-4"), "cameras[4].distortion.p2", "write e.g. 1.0e-5"),
    (("rvec: [2.853242, 0.062604, 0.683887]", "rvec: [2.853242, 0.062604]"), "cameras[0].rvec", "list of 3"),
    (("    tvec: [-0.158266, 0.901226, 2.795214]\n", ""), "cameras[1].tvec", "missing"),
    (("image_size: [2048, 2048]", "image_size: [2048, 2048.5]"), "cameras[0].image_size[1]", "an integer"),
    (("  - name: cam1", "  - name: cam0"), "cameras[1].name", "used twice"),
    (("  - name: cam2", "  - nmae: cam2"), "cameras[2].nmae", "unknown key"),
    (("format: dsim-cameras-calibration/1", "format: other/2"), "format", "expected"),
    (("{id: 3, name: te3", "{id: 4, name: te3"), "markers[3].id", "in order"),
    (("role: te, station: 5,", "role: te, station: 4,"), "markers[5].station", "two markers"),
    (("role: reference, position: [0.05, 0.2, 0.0]", "role: reference, position: [0.15, 0.03, 0.0]"), "markers",
     "not collinear"),
    (("role: reference, position: [0.25", "role: wing, position: [0.25"), "markers[13].role", "one of te, reference"),
]


@pytest.mark.parametrize("edit,field,problem", BAD, ids=[b[1] for b in BAD])
def test_a_bad_calibration_file_is_refused_naming_the_file_and_the_field(tmp_path, edit, field, problem):
    text = DEFAULT_PATH.read_text()
    assert edit[0] in text
    path = tmp_path / "cal.yaml"
    path.write_text(text.replace(edit[0], edit[1], 1))
    with pytest.raises(CalibrationError) as err:
        load(path)
    msg = str(err.value)
    assert msg.startswith(f"{path}: {field}:") and problem in msg, msg


def test_an_unreadable_calibration_file_is_refused(tmp_path):
    with pytest.raises(CalibrationError, match=r"nowhere\.yaml: cannot read the calibration file"):
        load(tmp_path / "nowhere.yaml")
    (tmp_path / "broken.yaml").write_text("cameras: [\n")
    with pytest.raises(CalibrationError, match=r"broken\.yaml: not valid YAML"):
        load(tmp_path / "broken.yaml")


# --- the process

def params(**kw):
    return {**Cameras.params, **kw}


@pytest.mark.parametrize("bad,name", [
    ({"noise_px": -0.1}, "noise_px"), ({"vibration_mm": float("nan")}, "vibration_mm"), ({"dropout": 1.0}, "dropout"),
    ({"dropout": -0.01}, "dropout"), ({"vibration_hz": 0.0}, "vibration_hz"), ({"led_half_angle_deg": 95.0},
                                                                               "led_half_angle_deg"),
    ({"seed": -1}, "seed"), ({"calibration": "/no/such/calibration.yaml"}, "calibration"),
])
def test_check_params_names_the_bad_parameter(bad, name):
    with pytest.raises(ValueError, match=rf"^{name}"):
        Cameras.check_params(params(**bad))
    Cameras.check_params(params())


def test_a_calibration_of_another_rig_is_refused(tmp_path):
    path = tmp_path / "four.yaml"
    path.write_text(dumps(Calibration(CAL.cameras[:4], CAL.layout)))
    with pytest.raises(ValueError, match=r"calibration: .*four\.yaml: the rig has 5 cameras.*file has 4 cameras"):
        Cameras.check_params(params(calibration=str(path)))


def test_hosts_yaml_reports_a_bad_camera_parameter(tmp_path):
    hosts = write_hosts(tmp_path / "hosts.yaml", "cameras: {module: processes.cameras, params: {noise_px: -1.0}}")
    with pytest.raises(ConfigError, match=r"cameras\.params: noise_px = -1\.0 must be"):
        load_hosts(hosts)


def test_the_truth_is_read_only_by_the_sim_driver():
    Cameras.check_truth()
    assert Cameras.input_patterns("sim") == ("truth.z", "truth.alpha")
    assert all(not v.name.startswith("truth.") for v in Cameras.variables("cameras", Cameras.params, "sim"))
    folder = Path(Cameras.__module__.replace(".", "/")).parent
    root = Path(__file__).resolve().parents[1]
    users = sorted(p.name for p in (root / folder).glob("*.py") if "truth." in p.read_text())
    assert users == ["sim.py"]
    for core in ("projection.py", "markers.py", "calibration.py"):
        assert not re.search(r"^\s*(import|from)\s+(zenoh|dsim)\b", (root / folder / core).read_text(), re.M), core


def test_the_process_emits_centroids_at_250_hz_that_follow_the_truth(up, tmp_path):
    u = up("""\
        cameras:
          module: processes.cameras
          params: {noise_px: 0.01, dropout: 0.0, vibration_mm: 0.0}
        """, session="camtest")
    router = load_hosts(u.hosts).hosts["localhost"].router
    bus = Bus("camtest", "truthsim", zenoh_settings=peer(router), inputs=["cameras.*"],
              outputs=[Var("truth.z", shape=(12,), unit="mm"), Var("truth.alpha", unit="deg")]).open()
    try:
        twin = CameraTwin(CAL)
        first = wait_for(lambda: bus.read("cameras.centroids"), 30, what="the first centroids")
        assert first.value.shape == (5, 15, 2) and np.abs(first.value - twin.ideal(np.zeros(12), 0.0)).max() < 0.1
        text = wait_for(lambda: bus.value("cameras.calibration"), 10, what="the calibration")
        assert text == DEFAULT_PATH.read_text()

        bus.take("cameras.centroids")
        bus.take("cameras.frame")
        got, frames, t0 = [], [], time.monotonic()

        def collect(n):
            got.extend(bus.take("cameras.centroids"))
            frames.extend(bus.take("cameras.frame"))
            return len(got) >= n

        wait_for(lambda: collect(300), 20, what="300 frames")
        elapsed = time.monotonic() - t0
        assert 200 < len(got) / elapsed < 300, (len(got), elapsed)
        assert all(s.value.shape == (5, 15, 2) for s in got)
        frame_at = {s.t_ns: s.value for s in frames}  # one exposure stamps both streams of a frame
        t = np.array([s.t_ns for s in got if s.t_ns in frame_at])
        k = np.array([frame_at[x] for x in t])
        assert len(t) >= len(got) - 2
        assert (np.diff(k) >= 1).all() and 249.0 < (k[-1] - k[0]) / ((t[-1] - t[0]) * 1e-9) < 251.0

        z, alpha = np.linspace(-8.0, 8.0, 12), 12.0
        bus.write_many({"truth.z": z, "truth.alpha": alpha})
        bus.end_step()
        target = twin.ideal(z, alpha)
        wait_for(lambda: np.abs(bus.value("cameras.centroids") - target).max() < 0.1, 20,
                 what="centroids of the new truth")
        assert np.isnan(bus.value("cameras.centroids")).sum() == 0
    finally:
        bus.close()
