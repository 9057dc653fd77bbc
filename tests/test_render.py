"""Tests of taichi_cbr.io.render on small synthetic snapshots (no simulation, no GPU).

The rendering tests need an off-screen OpenGL (OSMesa: `apt-get install libosmesa6`);
they are skipped where it is missing.  The missing-library path is tested everywhere.
"""

import copy

import imageio.v3 as iio
import numpy as np
import pytest

from taichi_cbr.io import render
from taichi_cbr.io.render import (
    OSMESA_WINDOW,
    RenderingUnavailable,
    RenderOptions,
    SnapshotObserver,
    check_rendering_available,
    render_checkpoint,
    render_frame,
    write_gif,
)

MOULD_R = 0.075  # m, 150 mm mould
MOULD_H = 0.15  # m
BIG_R = 0.02  # m, the big isolated ball at the mould centre
SMALL = (320, 240)  # window size used by most tests, px


# --------------------------------------------------------------------------- synthetic snapshot


def cylinder_side(radius, height, n=24):
    """2*n triangles of a vertical cylinder side, base at z=0."""
    th = np.linspace(0.0, 2 * np.pi, n + 1)
    tris = []
    for a, b in zip(th[:-1], th[1:]):
        p0 = [radius * np.cos(a), radius * np.sin(a), 0.0]
        p1 = [radius * np.cos(b), radius * np.sin(b), 0.0]
        p2 = [p1[0], p1[1], height]
        p3 = [p0[0], p0[1], height]
        tris += [[p0, p1, p2], [p0, p2, p3]]
    return np.array(tris)


def disc(radius, z, n=24):
    th = np.linspace(0.0, 2 * np.pi, n + 1)
    return np.array([[[0, 0, z], [radius * np.cos(a), radius * np.sin(a), z],
                      [radius * np.cos(b), radius * np.sin(b), z]] for a, b in zip(th[:-1], th[1:])])


def box(centre, half):
    c, h = np.asarray(centre, float), np.asarray(half, float)
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h + c
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    return np.array([t for q in quads for t in ([corners[q[0]], corners[q[1]], corners[q[2]]],
                                                 [corners[q[0]], corners[q[2]], corners[q[3]]])])


def make_snapshot(shift_x=0.0, seed=0, n=30):
    """30 balls: one big class-1 ball at the mould centre (shifted by shift_x, m) and
    n-1 small class-0 balls in the bottom 35 mm; mould side + base + indenter box."""
    rng = np.random.default_rng(seed)
    rho = 0.06 * np.sqrt(rng.random(n - 1))
    th = rng.random(n - 1) * 2 * np.pi
    small = np.column_stack([rho * np.cos(th), rho * np.sin(th), 0.006 + 0.025 * rng.random(n - 1)])
    pos = np.vstack([[shift_x, 0.0, MOULD_H / 2], small])
    radius = np.r_[BIG_R, np.full(n - 1, 0.005)]
    cls = np.r_[1, np.zeros(n - 1)].astype(np.int32)
    side, base = cylinder_side(MOULD_R, MOULD_H), disc(MOULD_R, 0.0)
    indenter = box([0, 0, 0.15], [0.025, 0.025, 0.04])
    facets = np.concatenate([side, base, indenter])
    body = np.r_[np.zeros(len(side)), np.ones(len(base)), np.full(len(indenter), 2)].astype(np.int32)
    return {
        "format": "taichi_cbr.snapshot/1", "time": 0.25, "step": 100,
        "ball_position": pos, "ball_radius": radius, "ball_class": cls,
        "ball_velocity": rng.normal(size=(n, 3)) * 0.1,
        "ball_contact_force_magnitude": rng.random(n) * 50.0,
        "facet_vertices": facets, "facet_body": body,
        "body_roles": ["mould", "base", "indenter"],
        "gravity": np.array([0.0, 0.0, -9.81]),
    }


@pytest.fixture(scope="module")
def rendering():
    try:
        check_rendering_available()
    except RenderingUnavailable as exc:
        pytest.skip(f"off-screen rendering unavailable: {exc}")


def background_fraction(img, bg=(255, 255, 255)):
    return float(np.mean(np.all(img == np.array(bg, dtype=np.uint8), axis=-1)))


# --------------------------------------------------------------------------- frames


def test_frame_png_has_size_and_content(rendering, tmp_path):
    path = tmp_path / "frame.png"
    img = render_frame(make_snapshot(), RenderOptions(window_size=SMALL), caption="layer 2 · t = 0.250 s", path=path)
    assert img.shape == (240, 320, 3) and img.dtype == np.uint8
    back = iio.imread(path)
    assert back.shape[:2] == (240, 320)
    np.testing.assert_array_equal(back[..., :3], img)
    assert 0.2 < background_fraction(img) < 0.98  # something drawn, background still visible
    assert img.std() > 20
    assert not list(tmp_path.glob(".*"))  # no temp file left behind


def test_big_ball_colour_at_image_centre(rendering):
    # Side camera, parallel projection: the mould centre (= the big ball) maps to the image
    # centre.  Two classes with viridis: class 1 is viridis(1.0) = yellow (253, 231, 37).
    img = render_frame(make_snapshot(), RenderOptions(window_size=SMALL, camera="side"))
    h, w, _ = img.shape
    patch = img[h // 2 - 3:h // 2 + 4, w // 2 - 3:w // 2 + 4].reshape(-1, 3).astype(int)
    r, g, b = np.median(patch, axis=0)
    assert r > 150 and g > 130 and b < 110, (r, g, b)
    # The big ball is 40 mm across; 60 mm to the side there is mould, not yellow.
    off = img[h // 2, w // 2 + int(0.4 * h * 0.5)]
    assert off[2] > 150, off


def test_section_mode_renders_and_hides_off_slab_balls(rendering):
    snap = make_snapshot()
    full = render_frame(snap, RenderOptions(window_size=SMALL, camera="side", show_mould=False))
    # A slab of half width 1 mm around y=0 keeps the big ball (centre y=0) but drops most small ones.
    sec = render_frame(snap, RenderOptions(window_size=SMALL, section=True, section_half_width_m=0.001,
                                           show_mould=False))
    assert sec.shape == full.shape
    assert background_fraction(sec) > background_fraction(full)
    h, w, _ = sec.shape
    assert sec[h // 2, w // 2, 2] < 110  # big ball still there (yellow)
    # Default section with the mould: renders, not blank.
    img = render_frame(snap, RenderOptions(window_size=SMALL, section=True), caption="section")
    assert img.std() > 20


@pytest.mark.parametrize("color_by", ["speed", "contact_force", "displacement"])
def test_other_colourings_render(rendering, color_by):
    snap = make_snapshot()
    ref = snap["ball_position"] - 0.001
    img = render_frame(snap, RenderOptions(window_size=SMALL, color_by=color_by), reference_positions=ref)
    assert img.shape == (240, 320, 3) and img.std() > 20


def test_displacement_needs_reference(rendering):
    with pytest.raises(ValueError, match="reference_positions"):
        render_frame(make_snapshot(), RenderOptions(window_size=SMALL, color_by="displacement"))


def test_render_frame_does_not_modify_snapshot(rendering):
    snap = make_snapshot()
    before = copy.deepcopy(snap)
    ref = snap["ball_position"] + 0.002
    ref_before = ref.copy()
    for opts in (RenderOptions(window_size=SMALL, color_by="displacement"),
                 RenderOptions(window_size=SMALL, section=True, color_by="displacement")):
        render_frame(snap, opts, reference_positions=ref)
    assert snap.keys() == before.keys()
    for key, value in before.items():
        if isinstance(value, np.ndarray):
            np.testing.assert_array_equal(snap[key], value, err_msg=key)
            assert snap[key].dtype == value.dtype
        else:
            assert snap[key] == value, key
    np.testing.assert_array_equal(ref, ref_before)


def test_render_checkpoint_writes_two_views(rendering, tmp_path):
    paths = render_checkpoint(make_snapshot(), tmp_path / "out", RenderOptions(window_size=SMALL))
    assert [p.name for p in paths] == ["specimen.png", "section.png"]
    for p in paths:
        assert iio.imread(p).shape[:2] == (240, 320)


# --------------------------------------------------------------------------- GIF and observer


def test_gif_of_moving_balls(rendering, tmp_path):
    frames = [render_frame(make_snapshot(shift_x=dx), RenderOptions(window_size=SMALL, camera="side"))
              for dx in (-0.03, -0.01, 0.01, 0.03)]
    path = write_gif(frames, tmp_path / "movie.gif", fps=4)
    back = iio.imread(path, index=None)
    assert back.shape[0] == 4 and back.shape[1:3] == (240, 320)
    assert len({f.tobytes() for f in back}) == 4
    from PIL import Image

    with Image.open(path) as im:
        assert im.info.get("loop") == 0  # loop forever


def test_write_gif_rejects_bad_input(tmp_path):
    with pytest.raises(ValueError):
        write_gif([], tmp_path / "a.gif")
    with pytest.raises(ValueError, match="same shape"):
        write_gif([np.zeros((4, 4, 3), np.uint8), np.zeros((5, 4, 3), np.uint8)], tmp_path / "b.gif")


@pytest.fixture
def fake_render(monkeypatch):
    """Replace render_frame by a fast stub that records the calls."""
    calls = []

    def stub(snapshot, options=RenderOptions(), *, caption="", reference_positions=None, path=None):
        calls.append(caption)
        img = np.full((8, 8, 3), len(calls) % 256, np.uint8)
        if path is not None:
            iio.imwrite(path, img, extension=".png")
        return img

    monkeypatch.setattr(render, "render_frame", stub)
    return calls


def test_observer_renders_only_when_due(fake_render, tmp_path):
    obs = SnapshotObserver(tmp_path, interval_s=0.05)
    taken = []

    def snapshot_fn():
        taken.append(1)
        return make_snapshot()

    rendered = [obs.observe("compaction", round(0.01 * k, 10), snapshot_fn, caption=f"{k}", movie="forming")
                for k in range(21)]
    assert [k for k, r in enumerate(rendered) if r] == [0, 5, 10, 15, 20]
    assert len(taken) == 5 and obs.frames_rendered == 5
    # A new stage in the same movie gives a frame at once; another movie has its own clock.
    assert obs.observe("trim", 0.201, snapshot_fn, movie="forming")
    assert not obs.observe("trim", 0.202, snapshot_fn, movie="forming")
    assert obs.observe("penetration", 0.202, snapshot_fn, movie="penetration")
    assert obs.frames_rendered == 7 and obs.render_seconds_total >= 0
    paths = obs.finish()
    assert sorted(p.name for p in paths) == ["forming.gif", "penetration.gif"]
    assert iio.imread(tmp_path / "forming.gif", index=None).shape[0] == 6


def test_observer_thins_long_movies(fake_render, tmp_path):
    obs = SnapshotObserver(tmp_path, interval_s=1.0, max_frames_per_movie=4)
    for t in range(10):
        obs.observe("s", float(t), make_snapshot, caption=str(t), movie="m")
    # frames at t=0,1,2,3 -> thinned to 0,2 (interval 2) -> 5,7 -> thinned to 0,5 (interval 4)
    assert fake_render == ["0", "1", "2", "3", "5", "7"]
    assert obs.frames_kept() == {"m": 2}


def test_observer_disabled_is_noop(tmp_path):
    out = tmp_path / "never"
    obs = SnapshotObserver(out, interval_s=0.01, enabled=False)

    def boom():
        raise AssertionError("snapshot taken while disabled")

    assert obs.observe("s", 0.0, boom, movie="m") is False
    assert obs.still("x", make_snapshot()) is None
    assert obs.finish() == []
    assert not out.exists() and obs.frames_rendered == 0


def test_observer_end_to_end(rendering, tmp_path):
    obs = SnapshotObserver(tmp_path, interval_s=0.1, options=RenderOptions(window_size=SMALL, camera="side"))
    for k in range(7):  # t = 0 .. 0.3 s in 0.05 s steps -> frames at 0, 0.1, 0.2, 0.3
        t = 0.05 * k
        obs.observe("penetration", t, lambda: make_snapshot(shift_x=0.1 * t), caption=f"t = {t:.2f} s")
    still = obs.still("final", make_snapshot(), caption="final")
    assert still == tmp_path / "final.png" and still.exists()
    (gif,) = obs.finish()
    assert gif == tmp_path / "penetration.gif"
    assert iio.imread(gif, index=None).shape[0] == 4
    assert obs.frames_rendered == 5 and obs.seconds_per_frame > 0


# --------------------------------------------------------------------------- probe and options


def test_missing_osmesa_gives_clear_error(monkeypatch):
    monkeypatch.setenv("VTK_DEFAULT_OPENGL_WINDOW", OSMESA_WINDOW)
    monkeypatch.setenv("TAICHI_CBR_OSMESA_LIBRARY", "libOSMesaDoesNotExist.so.99")
    with pytest.raises(RenderingUnavailable, match="libosmesa6") as info:
        render_frame(make_snapshot(), RenderOptions(window_size=SMALL))
    assert isinstance(info.value, RuntimeError)
    assert "libOSMesaDoesNotExist.so.99" in str(info.value)
    with pytest.raises(RenderingUnavailable):  # cached: same answer again
        check_rendering_available()


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(color_by="height"), "color_by"),
        (dict(camera="top"), "camera"),
        (dict(window_size=(0, 10)), "window_size"),
        (dict(window_size=(800,)), "window_size"),
        (dict(cmap="no_such_map"), "cmap"),
        (dict(background="not-a-colour"), "background"),
        (dict(mould_opacity=1.5), "mould_opacity"),
        (dict(section_half_width_m=-0.01), "section_half_width_m"),
        (dict(section="yes"), "section"),
        (dict(clim=(1.0, 0.0)), "clim"),
    ],
)
def test_options_validation(kwargs, field):
    with pytest.raises(ValueError, match=field):
        RenderOptions(**kwargs)


def test_options_defaults_and_frozen():
    opts = RenderOptions(window_size=[640, 480])
    assert opts.window_size == (640, 480) and opts.color_by == "size_class" and opts.camera == "iso"
    with pytest.raises(Exception):
        opts.camera = "side"
