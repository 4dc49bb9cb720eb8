"""The replay buffer (paper §III-D, §VI-B): coverage-keeping replacement and a stable validation split."""

from __future__ import annotations

import numpy as np
import pytest

from processes.optimiser.domain import Domain
from processes.trainer.buffer import ReplayBuffer


def line(points, neighbours=2) -> ReplayBuffer:
    buf = ReplayBuffer(len(points), dim=1, n_out=1, neighbours=neighbours)
    for p in points:
        buf.add([p], [p])
    return buf


def densest_by_brute_force(stored: np.ndarray, new: np.ndarray, k: int) -> int:
    pts = np.vstack((stored, new))
    d = np.linalg.norm(stored[:, None, :] - pts[None, :, :], axis=2)
    return int(np.argmin(np.sort(d, axis=1)[:, 1:k + 1].mean(axis=1)))


def test_full_buffer_replaces_the_sample_in_the_densest_place():
    buf = line([0.0, 1.0, 2.0, 2.1, 2.3, 5.0])
    # mean distance to the 2 nearest (the newcomer 10 among the candidates' neighbours):
    # 0: (1 + 2)/2 = 1.5, 1: (1 + 1)/2 = 1, 2: (0.1 + 0.3)/2 = 0.2, 2.1: (0.1 + 0.2)/2 = 0.15,
    # 2.3: (0.2 + 0.3)/2 = 0.25, 5: (2.7 + 2.9)/2 = 2.8  ->  2.1 (slot 3) goes
    assert buf.add([10.0], [-1.0]) == 3
    np.testing.assert_array_equal(buf.x[:, 0], [0.0, 1.0, 2.0, 10.0, 2.3, 5.0])
    np.testing.assert_array_equal(buf.y[:, 0], [0.0, 1.0, 2.0, -1.0, 2.3, 5.0])


def test_the_newcomer_counts_as_a_neighbour():
    buf = line([0.0, 1.0, 2.0, 3.0, 4.0, 5.0])  # evenly spaced: slots 1…4 tie at 1 without the newcomer
    # with it: 3 has (0.05 + 1)/2 = 0.525, 4 has (0.95 + 1)/2 = 0.975, 2 has (1 + 1)/2 = 1
    assert buf.add([3.05], [0.0]) == 3


def test_the_newcomer_always_enters_even_onto_a_stored_point():
    buf = line([0.0, 1.0, 2.0, 3.0, 4.0, 5.0])
    assert buf.add([3.0], [-3.0]) == 3  # the newer measurement of a place supersedes the older
    assert buf.x[3, 0] == 3.0 and buf.y[3, 0] == -3.0 and len(buf) == 6


def test_default_rule_matches_brute_force_and_capacity_holds():
    rng = np.random.default_rng(0)
    buf = ReplayBuffer(30)
    for i in range(80):
        x, y = rng.uniform(-1, 1, 6), rng.uniform(0, 1, 2)
        expected = i if i < 30 else densest_by_brute_force(buf.x.copy(), x, 10)
        assert buf.add(x, y) == expected
        assert len(buf) == min(i + 1, 30) and buf.x.shape == (len(buf), 6) and buf.y.shape == (len(buf), 2)
        np.testing.assert_array_equal(buf.x[expected], x)
    assert buf.arrivals == 80


def test_distances_are_taken_in_the_domain_cube():
    domain = Domain(u=(-100.0, 100.0))  # physical u spans 12x alpha: the raw metric would be u-dominated
    rng = np.random.default_rng(1)
    cube, raw, phys = ReplayBuffer(25, domain=domain), ReplayBuffer(25), ReplayBuffer(25)
    slots = {"cube": [], "raw": [], "phys": []}
    for _ in range(60):
        xn, y = rng.uniform(-1, 1, 6), rng.uniform(0, 1, 2)
        slots["cube"].append(cube.add(domain.physical(xn), y))
        slots["raw"].append(raw.add(xn, y))  # the caller normalising itself
        slots["phys"].append(phys.add(domain.physical(xn), y))  # no domain: physical distances
    assert slots["cube"] == slots["raw"]
    assert slots["cube"] != slots["phys"]
    np.testing.assert_allclose(cube.x, domain.physical(raw.x))  # stored as passed


def test_split_is_stable_nested_and_right_sized():
    rng = np.random.default_rng(2)
    buf = ReplayBuffer(1000, seed=3)
    for _ in range(200):
        buf.add(rng.uniform(-1, 1, 6), rng.uniform(0, 1, 2))
    train, val = buf.split()
    assert len(val) == 50 and len(train) == 150  # 10 full blocks of 20 keys
    assert np.array_equal(np.union1d(train, val), np.arange(200)) and not np.intersect1d(train, val).size
    assert len(buf.split(0.1)[1]) == 20 and set(buf.split(0.1)[1]) <= set(val)
    assert len(buf.split(0.0)[1]) == 0 and len(buf.split(1.0)[0]) == 0
    for _ in range(37):
        buf.add(rng.uniform(-1, 1, 6), rng.uniform(0, 1, 2))
    later_val = buf.split()[1]
    np.testing.assert_array_equal(later_val[later_val < 200], val)  # earlier folds unchanged
    assert 0.2 < len(later_val) / len(buf) < 0.3
    with pytest.raises(ValueError, match="validation_fraction 1.5"):
        buf.split(1.5)


def test_split_survives_replacement_and_is_seeded():
    def filled(seed: int) -> tuple[ReplayBuffer, np.ndarray]:
        rng = np.random.default_rng(4)
        buf = ReplayBuffer(40, seed=seed)
        for _ in range(40):
            buf.add(rng.uniform(-1, 1, 6), rng.uniform(0, 1, 2))
        return buf, rng

    buf, rng = filled(5)
    fold = np.zeros(40, bool)
    fold[buf.split()[1]] = True
    x_before = buf.x.copy()
    replaced = {buf.add(rng.uniform(-1, 1, 6), rng.uniform(0, 1, 2)) for _ in range(15)}
    kept = np.all(buf.x == x_before, axis=1)
    assert len(buf) == 40 and replaced and not kept[list(replaced)].any()
    fold_now = np.zeros(40, bool)
    fold_now[buf.split()[1]] = True
    np.testing.assert_array_equal(fold_now[kept], fold[kept])
    np.testing.assert_array_equal(filled(5)[0].split()[1], filled(5)[0].split()[1])
    assert not np.array_equal(filled(5)[0].split()[1], filled(6)[0].split()[1])


def test_bad_samples_are_rejected_naming_the_sample():
    buf = ReplayBuffer(10)
    for _ in range(3):
        buf.add(np.zeros(6), np.zeros(2))
    with pytest.raises(ValueError, match=r"sample 3 has NaN/inf: x \[0.0, nan"):
        buf.add([0.0, np.nan, 0, 0, 0, 0], [0.5, 0.05])
    with pytest.raises(ValueError, match=r"sample 3 has NaN/inf: .*y \[inf, 0.05\]"):
        buf.add(np.zeros(6), [np.inf, 0.05])
    with pytest.raises(ValueError, match=r"sample 3: x \(5,\), y \(2,\), expected \(6,\), \(2,\)"):
        buf.add(np.zeros(5), np.zeros(2))
    assert len(buf) == 3 and buf.arrivals == 3
    with pytest.raises(ValueError, match="read-only"):
        buf.x[0, 0] = 1.0
    with pytest.raises(ValueError, match="capacity 5"):
        ReplayBuffer(5)
    with pytest.raises(ValueError, match="domain has dim 6, buffer 3"):
        ReplayBuffer(20, dim=3, domain=Domain())
