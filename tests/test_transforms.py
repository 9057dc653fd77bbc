"""Curve transforms (lab/transforms.py): what each does, and their round trips to 1e-9."""

import numpy as np
import pytest

from taichi_cbr.lab.cbr import seating_correction
from taichi_cbr.lab.transforms import Chain, FrameCompliance, Seating, transform_from_dict


def random_curve(rng, n=200, max_depth=10.0):
    depth = np.sort(rng.uniform(0.0, max_depth, n))
    depth[0] = 0.0
    force = np.cumsum(rng.uniform(0.0, 0.2, n))  # rising, kN
    return depth, force


TRANSFORMS = [Seating(0.7, 1.3), Seating(0.4, 0.0), Seating(0.0, 2.0), FrameCompliance(0.05),
              Chain((Seating(0.5, 1.0), FrameCompliance(0.02))), Chain((FrameCompliance(0.1), Seating(0.3, 0.8)))]


@pytest.mark.parametrize("transform", TRANSFORMS, ids=lambda t: repr(t))
def test_round_trips_on_random_curves(transform):
    rng = np.random.default_rng(7)
    for _ in range(5):
        depth, force = random_curve(rng)
        rec_d, rec_f = transform.apply(depth, force)
        back_d, back_f = transform.invert(rec_d, rec_f)
        assert np.max(np.abs(back_d - depth)) < 1e-9
        assert np.array_equal(back_f, force)
        # and the other way: a recorded curve in the range of apply comes back from invert
        again_d, again_f = transform.apply(back_d, back_f)
        assert np.max(np.abs(again_d - rec_d)) < 1e-9


def test_frame_compliance_stretches_depth_by_c_times_force():
    depth = np.array([0.0, 1.0, 2.0, 5.0])
    force = np.array([0.0, 2.0, 3.0, 10.0])
    measured, same_force = FrameCompliance(0.05).apply(depth, force)
    assert np.allclose(measured - depth, 0.05 * force, rtol=0, atol=1e-15)
    assert np.array_equal(same_force, force)
    assert np.array_equal(FrameCompliance(0.0).apply(depth, force)[0], depth)


def test_seating_shifts_the_start_by_d0_and_joins_the_shifted_curve_after_the_toe():
    d0, toe = 0.8, 1.2
    s = np.linspace(0.0, np.sqrt(8.0), 4001) ** 2  # dense near 0: evenly spaced recorded depths on the toe
    force = 3.0 * s  # a straight true curve, kN
    x, f = Seating(d0, toe).apply(s, force)
    assert x[0] == pytest.approx(d0)  # the curve starts (force 0) at d0
    assert np.all(np.diff(x) > 0)
    # beyond d0 + L it is the true curve shifted by d0 + L/2
    beyond = x >= d0 + toe
    assert np.allclose(x[beyond] - s[beyond], d0 + toe / 2, atol=1e-12)
    # on the toe the slope dF/dx rises from 0 to the true slope: concave upward
    on_toe = (x > d0) & (x < d0 + toe)
    slope = np.diff(f) / np.diff(x)
    toe_slope = slope[on_toe[1:] & on_toe[:-1]]
    assert toe_slope[0] < 0.05 * 3.0 and np.all(np.diff(toe_slope) > 0) and toe_slope[-1] == pytest.approx(3.0, rel=0.01)
    # recorded depths below d0 carry no true penetration
    assert np.array_equal(Seating(d0, toe).invert([0.0, 0.5 * d0, d0], [0.0, 0.0, 0.0])[0], [0.0, 0.0, 0.0])
    # the lab's seating correction takes off d0 + L/2 (the tangent of the straight part)
    lab_d = np.arange(0.0, 10.0, 0.1)  # a lab recording every 0.1 mm
    lab_f = np.interp(lab_d, x, f, left=0.0)
    _, _, offset, applied = seating_correction(lab_d, lab_f)
    assert applied and offset == pytest.approx(d0 + toe / 2, abs=0.02)


def test_chain_applies_in_order_and_inverts_in_reverse():
    seat, frame = Seating(0.5, 1.0), FrameCompliance(0.1)
    depth, force = np.linspace(0.0, 2.0, 41), np.linspace(0.0, 8.0, 41)
    chained = Chain((seat, frame)).apply(depth, force)[0]
    by_hand = frame.apply(*seat.apply(depth, force))[0]
    assert np.array_equal(chained, by_hand)
    assert not np.allclose(chained, Chain((frame, seat)).apply(depth, force)[0])


def test_to_dict_round_trip_and_validation():
    chain = Chain((Seating(0.5, 1.0), FrameCompliance(0.1)))
    assert transform_from_dict(chain.to_dict()) == chain
    assert Seating(0.5, 1.0).to_dict() == {"name": "seating", "shift_mm": 0.5, "toe_mm": 1.0}
    with pytest.raises(ValueError, match="shift_mm"):
        Seating(-0.1, 1.0)
    with pytest.raises(ValueError, match="toe_mm"):
        Seating(0.1, float("nan"))
    with pytest.raises(ValueError, match="compliance_mm_per_kN"):
        FrameCompliance(-1e-3)
    with pytest.raises(ValueError, match="same shape"):
        FrameCompliance(0.1).apply([0.0, 1.0], [0.0])
    with pytest.raises(ValueError, match=">= 0 mm"):
        Seating(0.1, 0.1).apply([-1.0], [0.0])
    with pytest.raises(ValueError, match="unknown curve transform"):
        transform_from_dict({"name": "creep"})
