"""Tests for taichi_cbr.lab.placement: no overlap (brute force), zone, existing balls, errors."""

import math
import time

import numpy as np
import pytest

from taichi_cbr.lab.placement import PlacementError, place_random_nonoverlapping

R_CYL = 0.075
EPS = 1e-12  # m, round-off allowance for the boundary checks


def mixed_radii(n, seed=0):
    """Radii from three very different classes (2.4-4.75, 6.6-8, 9.5-13.25 mm)."""
    rng = np.random.default_rng(seed)
    parts = [
        rng.uniform(2.375e-3, 4.75e-3, int(n * 0.8)),
        rng.uniform(6.6e-3, 8.0e-3, int(n * 0.15)),
        rng.uniform(9.5e-3, 13.25e-3, n - int(n * 0.8) - int(n * 0.15)),
    ]
    r = np.concatenate(parts)
    rng.shuffle(r)
    return r


def assert_no_overlap(pos, rad, pos_b=None, rad_b=None):
    """Brute force over all pairs (within one set, or between two sets)."""
    if pos_b is None:
        d = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=-1)
        s = rad[:, None] + rad[None, :]
        iu = np.triu_indices(len(rad), 1)
        gap = (d - s)[iu]
    else:
        d = np.linalg.norm(pos[:, None, :] - pos_b[None, :, :], axis=-1)
        gap = (d - (rad[:, None] + rad_b[None, :])).ravel()
    assert gap.min() >= -1e-12, f"overlap of {-gap.min():.3e} m"


def assert_inside(pos, rad, z_min, z_max, gap=0.0):
    rxy = np.hypot(pos[:, 0], pos[:, 1])
    assert np.all(rxy + rad + gap <= R_CYL + EPS)
    assert np.all(pos[:, 2] - rad - gap >= z_min - EPS)
    assert np.all(pos[:, 2] + rad + gap <= z_max + EPS)


def test_mixed_radii_never_overlap_and_stay_inside():
    rad = mixed_radii(400)
    pos = place_random_nonoverlapping(
        rad, cylinder_radius_m=R_CYL, z_min_m=0.01, z_max_m=0.11, rng=np.random.default_rng(1)
    )
    assert pos.shape == (400, 3)
    assert_no_overlap(pos, rad)
    assert_inside(pos, rad, 0.01, 0.11)


def test_dense_monodisperse_no_overlap():
    # packing fraction ~0.25 in the zone: many rejected tries, still exact
    rad = np.full(300, 4.0e-3)
    z_max = 300 * 4 / 3 * math.pi * 4e-3**3 / (math.pi * R_CYL**2 * 0.25)
    pos = place_random_nonoverlapping(
        rad, cylinder_radius_m=R_CYL, z_min_m=0.0, z_max_m=z_max, rng=np.random.default_rng(2)
    )
    assert_no_overlap(pos, rad)
    assert_inside(pos, rad, 0.0, z_max)


def test_wall_gap_respected():
    rad = mixed_radii(200, seed=4)
    pos = place_random_nonoverlapping(
        rad, cylinder_radius_m=R_CYL, z_min_m=0.0, z_max_m=0.1, rng=np.random.default_rng(3), wall_gap_m=2e-3
    )
    assert_inside(pos, rad, 0.0, 0.1, gap=2e-3)
    assert_no_overlap(pos, rad)


def test_order_of_output_matches_input_radii():
    # the zone is exactly as wide as the big ball, so its centre is forced to the axis
    rad = np.array([1e-3, 2e-3, 5e-3, 1e-3])
    pos = place_random_nonoverlapping(
        rad, cylinder_radius_m=5e-3, z_min_m=0.0, z_max_m=0.1, rng=np.random.default_rng(0)
    )
    assert np.hypot(pos[2, 0], pos[2, 1]) == pytest.approx(0.0, abs=1e-15)
    assert_no_overlap(pos, rad)


def test_existing_balls_are_respected():
    rng = np.random.default_rng(5)
    ex_rad = mixed_radii(250, seed=6)
    ex_pos = place_random_nonoverlapping(ex_rad, cylinder_radius_m=R_CYL, z_min_m=0.0, z_max_m=0.06, rng=rng)
    # new zone overlaps the top of the existing layer
    rad = mixed_radii(250, seed=7)
    pos = place_random_nonoverlapping(
        rad, cylinder_radius_m=R_CYL, z_min_m=0.03, z_max_m=0.10, rng=rng,
        existing_positions_m=ex_pos, existing_radii_m=ex_rad, label="layer 2",
    )
    assert_no_overlap(pos, rad)
    assert_no_overlap(pos, rad, ex_pos, ex_rad)
    assert_inside(pos, rad, 0.03, 0.10)


def test_existing_big_ball_blocks_its_space():
    # one big existing ball fills the middle; small balls must go around it
    ex_pos = np.array([[0.0, 0.0, 0.05]])
    ex_rad = np.array([0.04])
    rad = np.full(150, 3e-3)
    pos = place_random_nonoverlapping(
        rad, cylinder_radius_m=R_CYL, z_min_m=0.0, z_max_m=0.1, rng=np.random.default_rng(8),
        existing_positions_m=ex_pos, existing_radii_m=ex_rad,
    )
    assert np.all(np.linalg.norm(pos - ex_pos, axis=1) >= 0.043 - 1e-12)


def test_overfull_raises_placement_error_with_details():
    rad = np.full(500, 4.5e-3)  # ~0.9 packing fraction wanted: impossible
    with pytest.raises(PlacementError) as info:
        place_random_nonoverlapping(
            rad, cylinder_radius_m=0.03, z_min_m=0.0, z_max_m=0.06, rng=np.random.default_rng(0),
            max_tries_per_ball=200, label="layer 2", class_indices=np.full(500, 3),
        )
    err = info.value
    msg = str(err)
    assert isinstance(err, ValueError)
    assert msg.startswith("layer 2:")
    assert f"placed {err.placed} of 500" in msg
    assert "radius 4.500 mm" in msg and "size class 3" in msg
    assert "taller generation zone" in msg and "higher porosity" in msg
    assert 0 < err.placed < 500 and err.total == 500 and err.class_index == 3
    assert err.label == "layer 2"


def test_ball_that_cannot_fit_at_all():
    with pytest.raises(PlacementError, match="does not fit the generation zone"):
        place_random_nonoverlapping(
            [0.02], cylinder_radius_m=R_CYL, z_min_m=0.0, z_max_m=0.03, rng=np.random.default_rng(0)
        )
    with pytest.raises(PlacementError, match="does not fit"):
        place_random_nonoverlapping(
            [0.01], cylinder_radius_m=0.011, z_min_m=0.0, z_max_m=0.1, rng=np.random.default_rng(0), wall_gap_m=2e-3
        )


def test_deterministic_with_same_seed():
    rad = mixed_radii(300, seed=9)
    kw = dict(cylinder_radius_m=R_CYL, z_min_m=0.0, z_max_m=0.1)
    a = place_random_nonoverlapping(rad, rng=np.random.default_rng(42), **kw)
    b = place_random_nonoverlapping(rad, rng=np.random.default_rng(42), **kw)
    c = place_random_nonoverlapping(rad, rng=np.random.default_rng(43), **kw)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_empty_and_argument_errors():
    rng = np.random.default_rng(0)
    kw = dict(cylinder_radius_m=R_CYL, z_min_m=0.0, z_max_m=0.1, rng=rng)
    assert place_random_nonoverlapping([], **kw).shape == (0, 3)
    with pytest.raises(ValueError, match="radii_m"):
        place_random_nonoverlapping([1e-3, -1e-3], **kw)
    with pytest.raises(ValueError, match="z_max_m"):
        place_random_nonoverlapping([1e-3], cylinder_radius_m=R_CYL, z_min_m=0.1, z_max_m=0.1, rng=rng)
    with pytest.raises(ValueError, match="cylinder_radius_m"):
        place_random_nonoverlapping([1e-3], cylinder_radius_m=0.0, z_min_m=0.0, z_max_m=0.1, rng=rng)
    with pytest.raises(ValueError, match="existing"):
        place_random_nonoverlapping([1e-3], existing_positions_m=np.zeros((1, 3)), **kw)
    with pytest.raises(ValueError, match="existing"):
        place_random_nonoverlapping(
            [1e-3], existing_positions_m=np.zeros((2, 3)), existing_radii_m=[1e-3], **kw
        )
    with pytest.raises(ValueError, match="max_tries_per_ball"):
        place_random_nonoverlapping([1e-3], max_tries_per_ball=0, **kw)
    with pytest.raises(ValueError, match="class_indices"):
        place_random_nonoverlapping([1e-3], class_indices=[0, 1], **kw)


def test_speed_single_4_75_full_count():
    """6718 balls of 2.375-4.75 mm at packing fraction 0.30 (zone height chosen to get it)."""
    rng = np.random.default_rng(0)
    rad = rng.uniform(2.375e-3, 4.75e-3, 6718)
    height = (4 / 3 * math.pi * np.sum(rad**3)) / (math.pi * R_CYL**2 * 0.30)
    t0 = time.perf_counter()
    pos = place_random_nonoverlapping(rad, cylinder_radius_m=R_CYL, z_min_m=0.0, z_max_m=height, rng=rng)
    elapsed = time.perf_counter() - t0
    assert pos.shape == (6718, 3)
    assert elapsed < 10.0  # about 0.3 s here; generous for slow CI machines
