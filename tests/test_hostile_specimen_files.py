"""Hostile specimen files: a specimen.npz no forming can have written is refused when it is read,
before any simulation, with one sentence naming the file, the ball, the value and the allowed range
(taichi_cbr.engine.snapshot_check.validate_formed_specimen, validate_snapshot; io.checkpoint.load_checkpoint).

One tiny specimen is formed per module (single-9.5, preset tiny: ~5 s) and saved as
run_virtual_cbr saves specimen.npz; each test damages a copy. No test relies on the packing's
exact values: the balls it moves are chosen by where they are."""

import json
import math
import re
import shutil
from dataclasses import asdict

import numpy as np
import pytest

from taichi_cbr import __version__
from taichi_cbr.cli import main
from taichi_cbr.io.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from taichi_cbr.engine.snapshot_check import (OVERLAP_LIMIT, POROSITY_TOLERANCE, WALL_TOLERANCE, validate_formed_specimen,
                                       worst_overlap)


@pytest.fixture(scope="module")
def formed(tmp_path_factory):
    """(path, snapshot, metadata) of a formed tiny specimen, saved with run_virtual_cbr's metadata."""
    from taichi_cbr.lab.gradation import named_specimen
    from taichi_cbr.lab.params import MicroParameters
    from taichi_cbr.lab.specimen import form_specimen, get_protocol, scaled_spec

    spec = named_specimen("single-9.5", porosity=0.61)
    protocol, params = get_protocol("tiny"), MicroParameters()
    sim, result = form_specimen(spec, protocol, params, 1, progress=False, threads=1)
    sspec = scaled_spec(spec, protocol)
    spec_info = {"name": spec.name, "gradation": {"name": spec.gradation.name, "sieve_mm": list(spec.gradation.sieve_mm),
                                                 "passing_percent": list(spec.gradation.passing_percent)},
                 "porosity_target": spec.porosity, "diameter_m": sspec.diameter_m, "height_m": sspec.height_m,
                 "density_kg_m3": spec.density_kg_m3}
    meta = {"forming": result.to_dict(), "protocol": asdict(protocol), "params": params.to_dict(),
            "specimen": spec_info, "seed": 1, "package_version": __version__}
    path = save_checkpoint(tmp_path_factory.mktemp("formed") / "specimen.npz", sim.snapshot(), meta)
    snap, meta = load_checkpoint(path)
    return path, snap, meta


def copy_of(formed):
    _, snap, meta = formed
    return ({k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in snap.items()},
            json.loads(json.dumps(meta)))


def damaged(formed, tmp_path, damage, name="specimen.npz"):
    """A copy of the formed specimen, ``damage(snap, meta)`` applied, saved by the checkpoint module."""
    snap, meta = copy_of(formed)
    damage(snap, meta)
    return save_checkpoint(tmp_path / name, snap, meta)


def refusal(path) -> str:
    with pytest.raises(CheckpointError) as info:
        load_checkpoint(path)
    message = str(info.value)
    assert message.startswith(f"{path}: ") and "\n" not in message, message
    return message


def error_line(capsys, argv):
    """The CLI exits 2 with one 'taichi-cbr: error:' line and no traceback."""
    assert main(argv) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("taichi-cbr: error: "), captured.err
    assert "Traceback" not in captured.err + captured.out
    return lines[0]


def geometry(meta):
    f = meta["forming"]
    return f["mould_radius_m"], f["mould_height_m"], f["specimen_height_m"], meta["protocol"]["mould_resolution"]


def reach(snap, meta):
    """How far each ball reaches from the axis, normal to the nearest mould facet [m]."""
    res = geometry(meta)[3]
    normal = (2 * np.arange(res) + 1) * np.pi / res
    p = snap["ball_position"]
    return (p[:, :2] @ np.stack([np.cos(normal), np.sin(normal)])).max(axis=1) + snap["ball_radius"]


def interior(snap, meta, count=2):
    """The first ``count`` balls well clear of the mould's side, base and top (10 mm); None: all of them."""
    radius, _, height, _ = geometry(meta)
    p, r = snap["ball_position"], snap["ball_radius"]
    ok = np.flatnonzero((reach(snap, meta) < radius - 0.01) & (p[:, 2] - r > 0.01) & (p[:, 2] + r < height - 0.01))
    assert ok.size >= (count or 2)
    return [int(i) for i in (ok if count is None else ok[:count])]


def mm(value_m):
    return f"{value_m * 1e3:.4g} mm"


# --- the good file --------------------------------------------------------------------------------


def test_a_formed_specimen_passes_every_check(formed, tmp_path):
    path, snap, meta = formed
    load_checkpoint(path)
    validate_formed_specimen(snap, meta, str(path))
    # the packing has balls in the polygon's corners and touching the base: all within the tolerances
    radius = geometry(meta)[0]
    assert np.max(np.hypot(snap["ball_position"][:, 0], snap["ball_position"][:, 1]) + snap["ball_radius"]) > radius
    # a copy written back through the checkpoint module passes too
    assert load_checkpoint(damaged(formed, tmp_path, lambda s, m: None))[0]["ball_position"].shape == \
        snap["ball_position"].shape


def test_what_a_formed_specimen_may_have_passes(formed, tmp_path):
    height = geometry(formed[2])[2]

    def allowed(snap, meta):
        r_max = float(meta["forming"]["classes"][0].split("-")[1].split()[0]) / 2000
        inner = interior(snap, meta, None)
        i = inner[int(np.argmax(snap["ball_radius"][inner]))]  # the largest inner ball, grown a little
        snap["ball_radius"][i] = r_max * (1 + 5e-4)  # within the radius tolerance
        top = int(np.argmax(snap["ball_position"][:, 2]))
        snap["ball_position"][top] = [0.0, 0.0, height + 0.02]  # above the specimen, inside the mould
        meta["forming"]["porosity"] += 0.5 * POROSITY_TOLERANCE

    load_checkpoint(damaged(formed, tmp_path, allowed))


# --- 1. non-finite values ---------------------------------------------------------------------------


@pytest.mark.parametrize("key, index, value", [
    ("ball_position", (4, 2), np.nan), ("ball_position", (9, 0), np.inf), ("ball_velocity", (3, 1), np.nan),
    ("ball_velocity", (5, 2), -np.inf), ("ball_radius", 6, np.nan), ("ball_radius", 6, np.inf),
    ("ball_mass", 8, np.nan), ("ball_mass", 2, np.inf),
])
def test_non_finite_values_name_the_ball(formed, tmp_path, key, index, value):
    path = damaged(formed, tmp_path, lambda s, m: s[key].__setitem__(index, value))
    message = refusal(path)
    idx = [int(k) for k in np.atleast_1d(index)]
    ball = idx[0]
    assert f"{key}{idx} is {value}" in message and f"(ball {ball}" in message, message
    assert "must be a finite number" in message


# --- 2. radii -----------------------------------------------------------------------------------------


def test_radii_not_positive_or_outside_their_size_class(formed, tmp_path):
    snap, meta = copy_of(formed)
    label = meta["forming"]["classes"][0]
    d_min, d_max = (float(v) for v in label.replace("mm", "").split("-"))
    i = interior(snap, meta, 1)[0]
    for value, expected in ((0.0, f"ball_radius[{i}] is 0.0, must be > 0 (ball {i})"),
                            (-0.005, f"ball_radius[{i}] is -0.005, must be > 0 (ball {i})"),
                            (d_max / 2000 * 1.01, f"ball {i} has radius {mm(d_max / 2000 * 1.01)}, outside the radii "
                                                  f"{mm(d_min / 2000)} to {mm(d_max / 2000)} of its size class {label}"),
                            (d_min / 2000 * 0.9, f"ball {i} has radius {mm(d_min / 2000 * 0.9)}, outside the radii")):
        path = damaged(formed, tmp_path, lambda s, m: s["ball_radius"].__setitem__(i, value))
        message = refusal(path)
        assert expected in message, message
    # a size class the metadata does not record
    message = refusal(damaged(formed, tmp_path, lambda s, m: s["ball_class"].__setitem__(i, 3)))
    assert f"ball {i} has ball_class 3, the metadata records 1 size class (ball_class 0..0: {label})" in message


def test_radii_are_checked_against_the_recorded_gradation(formed, tmp_path):
    def other_gradation(snap, meta):
        meta["specimen"]["gradation"] = {"name": "fine", "sieve_mm": [2.36, 4.75], "passing_percent": [0.0, 100.0]}

    message = refusal(damaged(formed, tmp_path, other_gradation))
    assert "outside the radii 1.18 mm to 2.375 mm of the gradation fine" in message, message
    message = refusal(damaged(formed, tmp_path, lambda s, m: m["forming"].__setitem__("classes", ["2.36-4.75 mm"])))
    assert "of its size class 2.36-4.75 mm" in message, message


def test_fragment_radii_only_where_the_metadata_records_crushing(formed, tmp_path):
    def fragment(snap, meta):
        i = interior(snap, meta, 1)[0]
        snap["ball_radius"][i] *= 0.449  # a tetrahedral fragment's radius

    assert "outside the radii" in refusal(damaged(formed, tmp_path, fragment))

    def crushed(snap, meta):
        fragment(snap, meta)
        meta["crushing"] = {"min_fragment_radius_m": 1e-3}

    load_checkpoint(damaged(formed, tmp_path, crushed))


# --- 3. balls outside the mould --------------------------------------------------------------------------


def test_a_ball_outside_the_mould_side(formed, tmp_path):
    snap, meta = copy_of(formed)
    radius, *_ = geometry(meta)
    i = int(np.argmax(reach(snap, meta)))  # the ball nearest the side: pushed 20 % of its radius further out

    def out(s, m):
        xy = s["ball_position"][i, :2]
        s["ball_position"][i, :2] = xy * (1 + 0.2 * s["ball_radius"][i] / np.hypot(*xy))

    message = refusal(damaged(formed, tmp_path, out))
    r = snap["ball_radius"][i]
    assert f"ball {i} is outside the mould" in message and f"the mould's free inner radius is {mm(radius)}" in message
    assert f"allowed up to {mm(radius + WALL_TOLERANCE * r)}" in message, message


def test_a_ball_below_the_base_or_above_the_mould(formed, tmp_path):
    snap, meta = copy_of(formed)
    _, mould_top, _, _ = geometry(meta)
    low = int(np.argmin(snap["ball_position"][:, 2] - snap["ball_radius"]))
    message = refusal(damaged(formed, tmp_path, lambda s, m: s["ball_position"].__setitem__(
        (low, 2), s["ball_radius"][low] * 0.5)))
    assert f"ball {low} is below the mould's base" in message and \
        f"allowed down to {mm(-WALL_TOLERANCE * snap['ball_radius'][low])}" in message, message
    top = int(np.argmax(snap["ball_position"][:, 2]))
    message = refusal(damaged(formed, tmp_path, lambda s, m: s["ball_position"].__setitem__(top, [0.0, 0.0, mould_top])))
    assert f"ball {top} stands above the mould" in message and f"the mould is {mm(mould_top)} high" in message, message


# --- 4. overlaps no packing has ----------------------------------------------------------------------------


def test_two_balls_at_the_same_position(formed, tmp_path):
    snap, meta = copy_of(formed)
    i, j = interior(snap, meta)
    message = refusal(damaged(formed, tmp_path, lambda s, m: s["ball_position"].__setitem__(j, s["ball_position"][i])))
    assert f"balls {min(i, j)} and {max(i, j)} are at the same position" in message, message


def test_balls_overlapping_beyond_the_limit_and_within_it(formed, tmp_path):
    snap, meta = copy_of(formed)
    i, j = interior(snap, meta)
    p, r = snap["ball_position"], snap["ball_radius"]

    def place(gap_fraction):
        def damage(s, m):  # j beside i, overlapping by gap_fraction of the smaller radius
            d = r[i] + r[j] - gap_fraction * min(r[i], r[j])
            s["ball_position"][j] = p[i] + [d, 0.0, 0.0] if p[i, 0] < 0 else p[i] - [d, 0.0, 0.0]
        return damage

    message = refusal(damaged(formed, tmp_path, place(0.6)))
    pair = re.search(r"balls (\d+) and (\d+) overlap by ([0-9.]+) mm, (\d+)% of the smaller radius", message)
    assert pair and j in (int(pair[1]), int(pair[2])) and int(pair[4]) >= 60, message  # j moved: every deep overlap is j's
    assert f"allowed up to {OVERLAP_LIMIT:.0%}" in message
    # a ball moved onto a neighbour by a tenth of a radius: deeper than any formed packing, below the limit
    inner = set(interior(snap, meta, None))
    a, b = next((int(x), int(y)) for x, y in snap["contact_pairs"] if x in inner and y in inner)

    def nudge(depth, recorded=None):
        def damage(s, m):
            ab = p[b] - p[a]
            s["ball_position"][a] = p[a] + depth * min(r[a], r[b]) * ab / np.linalg.norm(ab)
            if recorded is not None:  # a specimen formed soft records deeper overlaps
                m["forming"]["packing"]["overlap_max_over_radius"] = recorded
        return damage

    load_checkpoint(damaged(formed, tmp_path, nudge(0.1)))
    message = refusal(damaged(formed, tmp_path, nudge(0.3)))  # 0.3 r deeper onto b
    pair = re.search(r"balls (\d+) and (\d+) overlap by", message)
    assert pair and a in (int(pair[1]), int(pair[2])) and "a formed packing overlaps by about 0.1%" in message, message
    load_checkpoint(damaged(formed, tmp_path, nudge(0.3, recorded=0.3)))  # allowed: twice what the forming recorded
    message = refusal(damaged(formed, tmp_path, nudge(0.3, recorded=0.1)))
    assert "allowed up to 25%" in message, message


def test_overlap_search_matches_every_pair_and_answers_extreme_inputs():
    for seed in range(10):
        rng = np.random.default_rng(seed)
        p, r = rng.uniform(0, 0.08, (300, 3)), rng.uniform(0.002, 0.006, 300)
        d = np.linalg.norm(p[:, None] - p[None], axis=2)
        f = (r[:, None] + r[None] - d) / np.minimum(r[:, None], r[None])
        np.fill_diagonal(f, -np.inf)
        found = worst_overlap(p, r, OVERLAP_LIMIT)
        if f.max() <= OVERLAP_LIMIT:
            assert found is None
        else:
            assert found is not None and math.isclose(found[3], f.max()) and found[0] < found[1]
            assert {found[0], found[1]} == set(int(k) for k in np.unravel_index(np.argmax(f), f.shape))
    # 4913 balls on a jittered lattice (touching, not overlapping): well under a second
    rng = np.random.default_rng(0)
    lattice = np.stack(np.meshgrid(*[np.arange(17)] * 3, indexing="ij"), -1).reshape(-1, 3) * 0.0101
    p, r = lattice + rng.normal(0, 1e-4, lattice.shape), rng.uniform(0.00475, 0.005, len(lattice))
    assert worst_overlap(p, r) is None
    p[100] = p[2000] + 1e-4
    assert worst_overlap(p, r)[:2] == (100, 2000)
    # thousands of coincident balls, or one ball far away: an answer, no overflow (its time is a
    # benchmark's to print, not a test's to assert: a loaded machine takes longer)
    assert worst_overlap(rng.normal(0, 1e-9, (5000, 3)), np.full(5000, 0.005)) is not None
    far = p.copy()
    far[100] = [1e300, -1e300, 1e299]
    assert worst_overlap(far, r) is None


# --- 5. porosity ---------------------------------------------------------------------------------------------


def test_a_porosity_the_balls_cannot_have(formed, tmp_path):
    recorded = formed[2]["forming"]["porosity"]
    message = refusal(damaged(formed, tmp_path, lambda s, m: m["forming"].__setitem__("porosity", recorded - 0.05)))
    assert f"the forming recorded {recorded - 0.05:.4f}" in message and \
        f"(allowed {recorded - 0.05 - POROSITY_TOLERANCE:.4f} to {recorded - 0.05 + POROSITY_TOLERANCE:.4f})" in message

    def fewer_balls(snap, meta):  # the last third of the balls taken away, the metadata kept
        n = len(snap["ball_radius"])
        keep = 2 * n // 3
        for key, value in list(snap.items()):
            if isinstance(value, np.ndarray) and value.ndim and value.shape[0] == n and key.startswith(("ball_", "wall_")):
                snap[key] = value[:keep]
        pairs = snap["contact_pairs"]
        both = np.all(pairs < keep, axis=1)
        for key in ("contact_pairs", "contact_shear_force", "contact_normal_force", "contact_history"):
            snap[key] = snap[key][both]

    message = refusal(damaged(formed, tmp_path, fewer_balls))
    assert "balls give a porosity of" in message and f"the forming recorded {recorded:.4f}" in message, message


# --- 6.-8. how the arrays are stored ---------------------------------------------------------------------------


def test_positions_stored_as_integers(formed, tmp_path):
    path = damaged(formed, tmp_path, lambda s, m: s.__setitem__(
        "ball_position", np.round(s["ball_position"] * 1e3).astype(np.int64)))
    message = refusal(path)
    assert "ball_position holds integers (dtype int64), must hold floating-point numbers in SI units (metres)" in message


def test_a_renamed_npy_file(formed, tmp_path):
    np.save(tmp_path / "positions.npy", formed[1]["ball_position"])
    path = tmp_path / "specimen.npz"
    shutil.move(tmp_path / "positions.npy", path)
    message = refusal(path)
    assert "a single NumPy array (an .npy file renamed .npz), not a taichi_cbr checkpoint" in message, message
    assert "TypeError" not in message


def test_a_short_radius_array_is_blamed(formed, tmp_path):
    n = len(formed[1]["ball_radius"])
    message = refusal(damaged(formed, tmp_path, lambda s, m: s.__setitem__("ball_radius", s["ball_radius"][:-1])))
    assert f"ball_radius has shape ({n - 1},)" in message and f"hold {n} balls" in message, message
    assert "ball_position has shape" not in message


# --- the command line: refused before any simulation ------------------------------------------------------------


@pytest.mark.parametrize("case, expected", [
    ("outside", "is outside the mould"), ("same", "are at the same position"), ("integers", "holds integers"),
    ("porosity", "balls give a porosity of"), ("short", "ball_radius has shape"), ("npy", "a single NumPy array"),
])
def test_run_refuses_hostile_specimen_files_before_any_simulation(formed, tmp_path, capsys, case, expected):
    def outside(s, m):
        s["ball_position"][0, :2] = [m["forming"]["mould_radius_m"], 0.0]

    def same(s, m):
        i, j = interior(s, m)
        s["ball_position"][j] = s["ball_position"][i]

    damage = {"outside": outside, "same": same,
              "integers": lambda s, m: s.__setitem__("ball_position", (s["ball_position"] * 1e3).astype(np.int32)),
              "porosity": lambda s, m: m["forming"].__setitem__("porosity", 0.3),
              "short": lambda s, m: s.__setitem__("ball_radius", s["ball_radius"][:-2])}
    if case == "npy":
        path = tmp_path / "specimen.npz"
        with open(path, "wb") as fh:
            np.save(fh, formed[1]["ball_position"])
    else:
        path = damaged(formed, tmp_path, damage[case])
    out = tmp_path / "o"
    line = error_line(capsys, ["run", "--specimen-file", str(path), "--out", str(out), "--quiet", "--no-snapshots"])
    assert f"--specimen-file {path}" in line and expected in line, line
    assert not out.exists()
