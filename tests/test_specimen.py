"""Specimen forming (paper 3.2): three layers reach their target heights on a tiny specimen."""

import numpy as np
import pytest

from taichi_cbr.io.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from taichi_cbr.lab.gradation import named_specimen, particle_counts
from taichi_cbr.lab.specimen import FormingError, FormingProtocol, form_specimen, get_protocol, scaled_spec


@pytest.fixture(scope="module")
def tiny_specimen():
    spec = named_specimen("single-9.5", porosity=0.60)
    sim, result = form_specimen(spec, "tiny", seed=3, progress=False)
    return spec, sim, result


def test_tiny_specimen_forms_three_layers_at_their_target_heights(tiny_specimen):
    spec, sim, result = tiny_specimen
    r_max = 13.2e-3 / 2
    assert [round(L.target_height_m, 4) for L in result.layers] == [0.04, 0.08, 0.12]
    for layer in result.layers:
        assert abs(layer.compacted_height_m - layer.target_height_m) < r_max
        assert abs(layer.rebound_height_m - layer.target_height_m) < r_max
        assert layer.peak_plate_stress_Pa <= get_protocol("tiny").compaction_stress_cap_Pa * 1.05
    # counts by eq. 17 on the tiny mould, all placed
    planned = particle_counts(scaled_spec(spec, get_protocol("tiny")))
    assert result.counts_planned == list(planned) == result.counts_placed
    assert sim.n == sum(planned)
    # every ball is inside the mould and below the specimen top
    pos, rad = sim.positions(), sim.radii()
    corner = result.mould_radius_m / np.cos(np.pi / get_protocol("tiny").mould_resolution)  # polygon corners
    assert np.all(np.hypot(pos[:, 0], pos[:, 1]) + rad <= corner + 1e-4)
    assert np.all(pos[:, 2] - rad >= -1e-4)
    assert np.all(pos[:, 2] + rad <= 0.12 + r_max)
    assert 0.4 < result.porosity < 0.75
    assert result.coordination_number > 1.0
    # stages are recorded with their simulated and wall times
    stages = {s.stage for s in result.stages}
    assert {"generation", "gravity", "compaction", "plate removal"} <= stages
    assert all(s.sim_time_s >= 0 and s.wall_time_s >= 0 for s in result.stages)


def test_formed_specimen_checkpoint_round_trip(tiny_specimen, tmp_path):
    _, sim, result = tiny_specimen
    path = save_checkpoint(tmp_path / "spec.npz", sim.snapshot(), {"forming": result.to_dict()})
    snap, meta = load_checkpoint(path)
    assert meta["forming"]["n_balls"] == sim.n
    assert np.array_equal(snap["ball_position"], sim.positions())
    assert snap["body_roles"][:2] == ["base", "mould"]
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(CheckpointError, match="not a readable"):
        load_checkpoint(tmp_path / "bad.npz")
    with pytest.raises(CheckpointError, match="no such"):
        load_checkpoint(tmp_path / "missing.npz")


def test_porosity_the_packing_cannot_reach_stops_with_a_clear_error():
    """Far too many balls: layer 1 jams high at the stress cap (accepted: a lower layer may, while
    it leaves room for the next), then layer 2's balls do not fit their generation zone, or a
    layer's compaction stalls; either error names the layer and asks for a higher porosity."""
    spec = named_specimen("single-13.2", porosity=0.30)
    with pytest.raises(FormingError, match=r"layer [23]: (compaction stalled at [0-9.]+ mm \(target [0-9.]+ mm\)"
                                           r".*porosity reached|could not place ball .*higher porosity)"):
        form_specimen(spec, "tiny", seed=1, progress=False)


def test_a_lower_layer_jammed_above_its_target_is_accepted_and_the_next_layers_reach_theirs():
    """A weak stress cap (5 kPa) and a 1 mm tolerance: layer 1 of tiny single-9.5 (seed 1) jams
    above its 40 mm, beyond the tolerance; it is accepted (the note says so), and layers 2 and 3,
    compacted onto it, still reach 80 and 120 mm within the tolerance. Measured on three
    trajectories of the seed (two CPUs, two engine arithmetics): layer 1 at 42.5-44.7 mm, layers
    2 and 3 within 0.6 and 0.8 mm (with a 10 kPa cap layer 1 jammed only 1.8 mm high on one)."""
    protocol = get_protocol("tiny", compaction_stress_cap_Pa=5e3, height_tolerance_m=1e-3)
    _, res = form_specimen(named_specimen("single-9.5", porosity=0.61), protocol, seed=1, progress=False)
    first, second, third = res.layers
    assert first.compacted_height_m > first.target_height_m + protocol.height_tolerance_m
    notes = [st.note for st in res.stages if st.stage == "compaction"]
    assert "jammed" in notes[0] and "next layer presses it further" in notes[0]
    assert "jammed" not in notes[1] + notes[2]
    for layer in (second, third):
        assert abs(layer.compacted_height_m - layer.target_height_m) <= 1e-3


def test_a_layer_ending_short_is_topped_up_and_without_top_ups_names_the_porosity():
    """tiny single-19 at 0.80, far above the 0.70 its loose packing reaches (a third fewer balls than
    that packing needs): a layer's surface ends short of its target on any trajectory (measured:
    layer 2 at 68.2-68.3 mm of 80 mm on three). Without top-ups that is the "too few balls" error
    naming the porosity; with them, balls of the class are added above the surface until the plate
    reaches the target, and the result says how many."""
    spec = named_specimen("single-19", porosity=0.80)
    with pytest.raises(FormingError, match=r"layer \d: too few balls to reach the target height .* the target "
                                           r"porosity 0.800 is too high"):
        form_specimen(spec, get_protocol("tiny", top_up_rounds=0), seed=3, progress=False)
    _, res = form_specimen(spec, "tiny", seed=3, progress=False)
    added = [layer.top_up_balls for layer in res.layers]
    assert sum(added) > 0
    assert res.n_balls == sum(res.counts_planned) + sum(added) == sum(res.counts_placed)
    for layer in res.layers:  # the tolerance: the smallest radius
        assert abs(layer.compacted_height_m - layer.target_height_m) <= 9.5e-3
    assert any(st.stage == "top-up" and "below the target" in st.note for st in res.stages)


def test_balls_that_do_not_fit_their_zone_name_the_layer():
    spec = named_specimen("single-4.75", porosity=0.05)
    with pytest.raises(FormingError, match="layer 1"):
        form_specimen(spec, get_protocol("tiny", placement_tries=50), seed=1, progress=False)


@pytest.mark.parametrize("kwargs, message", [
    (dict(vibration_cycles=-1), "vibration_cycles"), (dict(top_up_rounds=1.5), "top_up_rounds"),
    (dict(compaction_stress_cap_Pa=0.0), "compaction_stress_cap_Pa"),
    (dict(generation_tops=(0.5, 0.4, 1.0)), "generation_tops"), (dict(servo_alpha=1.5), "servo_alpha"),
    (dict(mould_height_factor=0.9), "mould_height_factor"),
])
def test_protocol_validation(kwargs, message):
    with pytest.raises(ValueError, match=message):
        FormingProtocol(**kwargs)


def test_unknown_preset():
    with pytest.raises(ValueError, match="paper, fast, tiny"):
        get_protocol("huge")


def test_forming_resumes_after_the_last_saved_layer_exactly(tmp_path):
    spec = named_specimen("single-9.5", porosity=0.61)
    sim_a, res_a = form_specimen(spec, "tiny", seed=4, progress=False, checkpoint_dir=tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"forming_layer{k}.npz" for k in (1, 2, 3)]
    (tmp_path / "forming_layer3.npz").unlink()  # as if the run had been stopped during layer 3
    sim_b, res_b = form_specimen(spec, "tiny", seed=4, progress=False, checkpoint_dir=tmp_path)
    assert res_b.resumed_from_layer == 2 and res_a.resumed_from_layer == 0
    assert np.array_equal(sim_a.positions(), sim_b.positions())
    assert [L.rebound_height_m for L in res_a.layers] == [L.rebound_height_m for L in res_b.layers]
    # other inputs do not pick up these checkpoints
    _, res_c = form_specimen(spec, "tiny", seed=5, progress=False, checkpoint_dir=tmp_path)
    assert res_c.resumed_from_layer == 0
