"""Blob centroids from synthetic IR images: pixel-integrated Gaussian spots at known sub-pixel positions."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import erf

from processes.vision.blobs import blobs, centroids, frame_centroids


def spots(shape, centres, *, sigma=1.5, peak=200.0, noise=0.0, dtype=np.uint8, seed=0) -> np.ndarray:
    """Gaussian spots integrated over each pixel (pixel i spans [i - 0.5, i + 0.5]), noise, rounding, clipping."""
    h, w = shape
    img = np.zeros(shape)
    edge = lambda n, c: 0.5 * erf((np.arange(n + 1) - 0.5 - c) / (np.sqrt(2) * sigma))  # noqa: E731
    for u, v in centres:
        img += peak * 2 * np.pi * sigma ** 2 * np.outer(np.diff(edge(h, v)), np.diff(edge(w, u)))
    img += noise * np.random.default_rng(seed).standard_normal(shape)
    return np.clip(np.round(img), 0, np.iinfo(dtype).max).astype(dtype)


def grid_centres(rng, n_side=4, size=256, margin=25):
    """Spots on a grid with sub-pixel jitter: well apart, away from the edges."""
    g = np.linspace(margin, size - margin, n_side)
    uv = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
    return uv + rng.uniform(-3, 3, uv.shape)


def match(found, true):
    """Error (px) of each true spot's nearest found centroid."""
    return np.linalg.norm(found[:, None] - true[None], axis=2).min(axis=0)


@pytest.mark.parametrize("sigma", [1.2, 1.5, 2.5])
def test_sub_pixel_accuracy_at_good_snr(sigma):
    rng = np.random.default_rng(1)
    for seed in range(5):
        true = grid_centres(rng)
        found = centroids(spots((256, 256), true, sigma=sigma, noise=2.0, seed=seed), 40)
        assert len(found) == len(true)
        assert match(found, true).max() < 0.05


def test_sixteen_bit_images():
    true = grid_centres(np.random.default_rng(2))
    img = spots((256, 256), true, peak=40000.0, noise=300.0, dtype=np.uint16)
    found = centroids(img, 8000)
    assert len(found) == len(true) and match(found, true).max() < 0.05


def test_noise_degrades_gracefully():
    true = grid_centres(np.random.default_rng(3))
    found = centroids(spots((256, 256), true, noise=8.0, seed=4), 50)
    assert len(found) == len(true) and match(found, true).max() < 0.15


def test_saturated_spots_still_centred():
    true = grid_centres(np.random.default_rng(5))
    img = spots((256, 256), true, peak=2000.0, sigma=2.0)  # flat tops at 255
    assert (img == 255).sum() > 5 * len(true)
    found = centroids(img, 60)
    assert len(found) == len(true) and match(found, true).max() < 0.05


def test_blobs_touching_the_edge_are_dropped():
    true = np.array([[1.0, 100.0], [254.5, 60.0], [80.0, 0.5], [128.3, 127.7]])
    found = centroids(spots((256, 256), true), 40)
    np.testing.assert_allclose(found, true[3:], atol=0.05)


def test_area_filter_drops_hot_pixels_and_big_reflections():
    img = spots((256, 256), [(60.2, 60.7), (180.0, 180.0)], sigma=1.5)
    img[20, 200] = img[21, 200] = 255  # hot pixels: 2 px
    img[150:200, 20:80] = 230  # a reflection: 3000 px
    found = centroids(img, 40, min_area=3, max_area=2000)
    np.testing.assert_allclose(found, [(60.2, 60.7), (180.0, 180.0)], atol=0.05)


def test_a_neighbour_in_the_bounding_box_does_not_bias():
    """A spot lies inside an L-shaped blob's bounding box (40..69); each centroid counts its own pixels."""
    img = spots((128, 128), [(62.4, 60.6)], sigma=1.2)
    L = np.zeros_like(img, bool)
    L[40:44, 40:70] = L[40:70, 40:44] = True
    img[L] = 120
    v, u = np.nonzero(L)
    found = centroids(img, 40)
    np.testing.assert_allclose(found, sorted([(u.mean(), v.mean()), (62.4, 60.6)], key=lambda p: p[1]), atol=0.05)


def test_empty_and_invalid_images():
    assert centroids(np.zeros((64, 64), np.uint8), 40).shape == (0, 2)
    assert centroids(np.full((64, 64), 255, np.uint8), 40).shape == (0, 2)  # all bright: touches the edge
    with pytest.raises(ValueError, match="single-channel"):
        centroids(np.zeros((8, 8, 3), np.uint8), 40)
    with pytest.raises(ValueError, match="uint8 or uint16"):
        centroids(np.zeros((8, 8), np.float32), 0.5)


def test_frame_centroids_layout_keeps_the_brightest():
    bright = [(30.0, 30.0), (90.0, 30.0)]
    img = spots((128, 128), bright, peak=220.0)
    img = np.maximum(img, spots((128, 128), [(60.0, 100.0)], peak=60.0))  # a faint reflection
    out = frame_centroids([img, np.zeros_like(img)], 40, rows=2)
    assert out.shape == (2, 2, 2)
    np.testing.assert_allclose(out[0], bright, atol=0.05)
    assert np.isnan(out[1]).all()
    uv, weight = blobs(img, 40)
    assert len(uv) == 3 and weight.argmin() == 2
