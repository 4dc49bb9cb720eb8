"""The vision process on the bus: it follows the cameras twin's frames to the true shape, in real time."""

from __future__ import annotations

import numpy as np
import pytest

from dsim import Bus, Var
from dsim.config import load
from tests.conftest import fault_and_recovery, peer, wait_for


@pytest.fixture
def rig(up):
    u = up("""\
        cameras: {module: processes.cameras, params: {noise_px: 0.05, vibration_mm: 0.0}}
        vision: {module: processes.vision, params: {zero_frames: 50}}
        """, session="vistest")
    router = load(u.hosts).hosts["localhost"].router
    # the test plays the servos' and the turntable's twins
    bus = Bus("vistest", "truthsim", zenoh_settings=peer(router), inputs=["vision.*"],
              outputs=[Var("truth.z", shape=(12,), unit="mm"), Var("truth.alpha", unit="deg")]).open()
    try:
        yield u, bus
    finally:
        bus.close()


def test_vision_follows_the_true_shape(rig):
    u, bus = rig
    z, alpha = np.linspace(-8.0, 8.0, 12), 6.0
    bus.write_many({"truth.z": z, "truth.alpha": alpha})
    bus.end_step()
    wait_for(lambda: (v := bus.value("vision.z")) is not None and np.abs(v - z).max() < 0.3, 30,
             what="vision.z at the true shape")
    seen = []
    wait_for(lambda: seen.append(bus.value("vision.z")) or len(seen) >= 50, 10, interval=0.01, what="50 readings")
    rms = np.sqrt(np.mean((np.array(seen) - z) ** 2))
    assert rms < 0.3, rms
    assert bus.value("vision.valid").all()
    assert 0 < bus.value("vision.latency_ms") < 50
    assert bus.value("vision.reproj_px") < 0.5
    markers = bus.value("vision.markers")
    assert markers.shape == (15, 3) and np.isfinite(markers).all()


def test_rezero_on_the_jig_shape(rig, up):
    u, bus = rig
    bus.write_many({"truth.z": np.zeros(12), "truth.alpha": 0.0})
    bus.end_step()
    wait_for(lambda: (v := bus.value("vision.z")) is not None and np.abs(v).max() < 0.3, 30, what="the jig shape")
    before = bus.value("vision.zero")
    r = u.dsim("set", "vision.rezero", "1")
    assert r.returncode == 0, r.stdout + r.stderr
    wait_for(lambda: not np.array_equal(bus.value("vision.zero"), before), 20, what="a new zero")
    # the jig is where the layout says, up to the zero's own noise: a roll of the fitted F_B tilts it linearly
    # along the span (0.22 mm at the tip once, on a loaded CI machine whose vision skipped frames)
    assert np.abs(bus.value("vision.zero") - before).max() < 0.3
    readings = []
    wait_for(lambda: readings.append(bus.value("vision.z")) or len(readings) >= 30, 10, interval=0.01,
             what="30 readings")
    assert np.abs(np.mean(readings[-20:], axis=0)).max() < 0.15  # ~0.1 mm noise per reading, averaged


def test_the_natnet_driver_reconstructs_motives_3d_markers(up):
    """Motive streams labeled 3-D markers (m, tunnel frame) over UDP; vision fits F_B and gives z."""
    import socket

    from processes.cameras.calibration import load as load_calibration
    from processes.cameras.markers import body_positions, tunnel_positions
    from processes.vision.natnet import Frame, marker_array, pack
    from tests.conftest import free_port

    port = free_port()
    u = up(f"""\
        vision:
          module: processes.vision
          driver: natnet
          params: {{natnet_port: {port}, natnet_group: ""}}
        """, session="natnettest")
    router = load(u.hosts).hosts["localhost"].router
    bus = Bus("natnettest", "watcher", zenoh_settings=peer(router), inputs=["vision.*"]).open()
    layout = load_calibration().layout
    z = np.linspace(6.0, -6.0, 12)
    xyz = tunnel_positions(body_positions(layout, z), -4.0)  # metres, as Motive streams them
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    frame = [0]

    def send_and_check() -> bool:
        frame[0] += 1
        sender.sendto(pack(Frame(frame=frame[0], labeled=marker_array(np.arange(1, 16), xyz)), (4, 1)),
                      ("127.0.0.1", port))
        v = bus.value("vision.z")
        return v is not None and np.abs(v - z).max() < 0.01

    try:
        wait_for(send_and_check, 30, interval=0.01, what="vision.z from NatNet frames")
        assert bus.value("vision.valid").all()
        sender.sendto(b"garbage", ("127.0.0.1", port))  # counted and skipped, never fatal
        wait_for(send_and_check, 10, interval=0.01, what="frames after garbage")
    finally:
        sender.close()
        bus.close()


def spot_image(uv: np.ndarray, size: tuple[int, int], sigma: float = 1.6, peak: float = 200.0) -> np.ndarray:
    """An 8-bit IR image with a Gaussian spot at each (u, v) (NaN rows skipped)."""
    img = np.zeros((size[1], size[0]))
    r = np.arange(-6, 7)
    for u, v in uv[np.isfinite(uv).all(axis=1)]:
        iu, iv = int(round(u)), int(round(v))
        g = peak * np.exp(-((r[None, :] + iu - u) ** 2 + (r[:, None] + iv - v) ** 2) / (2 * sigma**2))
        img[iv - 6:iv + 7, iu - 6:iu + 7] += g
    return np.clip(img, 0, 255).astype(np.uint8)


def test_the_opencv_driver_finds_blobs_in_images(up, tmp_path):
    """Generic cameras: image sequences of the five cameras' views of a known shape -> vision.z."""
    import cv2

    from processes.cameras.calibration import load as load_calibration
    from processes.cameras.sim import CameraTwin

    cal = load_calibration()
    z = np.linspace(-5.0, 7.0, 12)
    uv = CameraTwin(cal).ideal(z, 3.0)  # (5, 15, 2)
    sources = []
    for k, cam in enumerate(cal.rig.cameras):
        img = spot_image(uv[k], (cam.width, cam.height))
        for i in range(2):
            cv2.imwrite(str(tmp_path / f"cam{k}_{i:02d}.png"), img)
        sources.append(str(tmp_path / f"cam{k}_%02d.png"))
    u = up(f"""\
        vision:
          module: processes.vision
          driver: opencv
          params: {{labelled: false, opencv_sources: {sources}}}
        """, session="opencvtest")
    router = load(u.hosts).hosts["localhost"].router
    bus = Bus("opencvtest", "watcher", zenoh_settings=peer(router), inputs=["vision.*"]).open()
    try:
        wait_for(lambda: (v := bus.value("vision.z")) is not None and bus.value("vision.valid").all()
                 and np.abs(v - z).max() < 0.3, 60, interval=0.05, what="vision.z from blob images")
        # camera 2 gives no image (its files gone, as a camera unplugged): the fault state, then back
        gone = tmp_path / "gone"
        gone.mkdir()
        fault_and_recovery(bus, "vision", lambda: [f.rename(gone / f.name) for f in tmp_path.glob("cam2_*.png")],
                           lambda: [f.rename(tmp_path / f.name) for f in gone.iterdir()],
                           f"opencv source {sources[2]!r} gives no images")
    finally:
        bus.close()
