"""Off-screen rendering of simulation snapshots: PNG frames, GIF movies, stills.

The renderer only ever reads *snapshots* (the plain dict of numpy arrays described in
``docs/snapshot-format.md``); it never touches a running simulation.  Lengths in a
snapshot are in m; the colour bars show displacement in mm, speed in m/s and contact
force in N.  The vertical axis is +z and the mould axis is the vertical line through
the centre of the mould's bounding box.

Rendering is done by PyVista/VTK without a display, through Mesa's OSMesa software
renderer.  Environment variables:

``VTK_DEFAULT_OPENGL_WINDOW``
    VTK's render-window class.  On Linux this module sets it to
    ``vtkOSOpenGLRenderWindow`` (OSMesa) when it is not already set; set it yourself
    (e.g. ``vtkEGLRenderWindow`` or ``vtkXOpenGLRenderWindow``) to use another back end.
``TAICHI_CBR_OSMESA_LIBRARY``
    Name (or path) of the OSMesa shared library that :func:`check_rendering_available`
    looks for when the OSMesa window is used; default ``libOSMesa.so.8`` (Debian/Ubuntu
    package ``libosmesa6``).  Tests point it at a non-existent name to simulate a
    machine without the library.

VTK does not raise when no OpenGL library can be loaded: the process segfaults.  So
before the first render :func:`check_rendering_available` looks for the OSMesa library
and runs a tiny off-screen render in a subprocess; if either fails it raises
:class:`RenderingUnavailable` telling what to install.  The result is cached per process
(per value of the two variables above).

Public API: :class:`RenderingUnavailable`, :func:`check_rendering_available`,
:class:`RenderOptions`, :func:`render_frame`, :func:`write_gif`,
:class:`SnapshotObserver`, :func:`render_checkpoint`.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import math
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np
from taichi_cbr.io.files import write_atomically

if sys.platform.startswith("linux") and not os.environ.get("VTK_DEFAULT_OPENGL_WINDOW"):
    os.environ["VTK_DEFAULT_OPENGL_WINDOW"] = "vtkOSOpenGLRenderWindow"

__all__ = [
    "RenderingUnavailable",
    "check_rendering_available",
    "RenderOptions",
    "render_frame",
    "write_gif",
    "SnapshotObserver",
    "render_checkpoint",
]

OSMESA_WINDOW = "vtkOSOpenGLRenderWindow"
DEFAULT_OSMESA_LIBRARY = "libOSMesa.so.8"
INSTALL_HINT = (
    "install Mesa's off-screen renderer (Debian/Ubuntu: `apt-get install libosmesa6`) "
    "or run the project's setup script"
)

COLOR_BY_CHOICES = ("size_class", "displacement", "speed", "contact_force")
CAMERA_CHOICES = ("iso", "side")
MOULD_ROLES = ("mould", "base")
ROLE_COLORS = {"plate": "#5b6f8a", "surcharge": "#c8963e", "indenter": "#b03a2e"}
OTHER_WALL_COLOR = "#8c8c8c"
MOULD_COLOR = "#6f7f8f"
SPHERE_RESOLUTION = 12  # theta and phi resolution of the ball glyph


class RenderingUnavailable(RuntimeError):
    """No usable off-screen OpenGL (OSMesa) on this machine; the message says what to install."""


# --------------------------------------------------------------------------- probe

_PROBE_CACHE: dict[tuple[str, str], str | None] = {}

_PROBE_CODE = """
import pyvista as pv
pv.global_theme.multi_samples = 1
p = pv.Plotter(off_screen=True, window_size=(32, 32))
p.add_mesh(pv.Sphere())
p.render()
img = p.screenshot()
p.close()
assert img.shape == (32, 32, 3), img.shape
print("ok")
"""


def _probe() -> str | None:
    """Return None when rendering works, otherwise the reason it does not."""
    window = os.environ.get("VTK_DEFAULT_OPENGL_WINDOW", "")
    if window == OSMESA_WINDOW:
        lib = os.environ.get("TAICHI_CBR_OSMESA_LIBRARY") or DEFAULT_OSMESA_LIBRARY
        try:
            ctypes.CDLL(lib)
        except OSError:
            found = None
            if lib == DEFAULT_OSMESA_LIBRARY:  # e.g. an older libOSMesa.so.6
                found = ctypes.util.find_library("OSMesa")
            if found is None:
                return (
                    f"off-screen rendering needs the OSMesa library {lib!r}, which could not "
                    f"be loaded: {INSTALL_HINT}."
                )
    try:
        proc = subprocess.run(
            [sys.executable, "-c", _PROBE_CODE],
            capture_output=True, text=True, timeout=120, env=dict(os.environ),
        )
    except subprocess.TimeoutExpired:
        return f"a test off-screen render did not finish within 120 s: {INSTALL_HINT}."
    if proc.returncode != 0 or "ok" not in proc.stdout:
        tail = (proc.stderr or proc.stdout).strip()[-800:]
        return (
            f"a test off-screen render failed (exit status {proc.returncode}, "
            f"VTK_DEFAULT_OPENGL_WINDOW={window or '<unset>'}): {INSTALL_HINT}.\n{tail}"
        )
    return None


def check_rendering_available() -> None:
    """Raise :class:`RenderingUnavailable` unless an off-screen render works here.

    The first call per process (per value of ``VTK_DEFAULT_OPENGL_WINDOW`` and
    ``TAICHI_CBR_OSMESA_LIBRARY``) loads the OSMesa library with ctypes and renders a
    32x32 image in a subprocess (about 1-2 s); later calls reuse the result.
    """
    key = (
        os.environ.get("VTK_DEFAULT_OPENGL_WINDOW", ""),
        os.environ.get("TAICHI_CBR_OSMESA_LIBRARY", ""),
    )
    if key not in _PROBE_CACHE:
        _PROBE_CACHE[key] = _probe()
    reason = _PROBE_CACHE[key]
    if reason is not None:
        raise RenderingUnavailable(reason)


def _pyvista():
    """Import PyVista after the probe (importing it never opens a window)."""
    check_rendering_available()
    import pyvista as pv

    pv.global_theme.multi_samples = 1
    return pv


# --------------------------------------------------------------------------- options


@dataclass(frozen=True)
class RenderOptions:
    """How a frame looks.

    window_size: (width, height) of the image, pixels.
    color_by: "size_class" (categorical, default), "displacement" (mm, needs
        reference positions), "speed" (m/s) or "contact_force" (N).
    cmap: matplotlib colormap name.
    section: draw only the balls whose centre lies in the slab |y - y_axis| <
        section_half_width_m around the vertical plane through the mould axis, the walls
        cut at that plane (back half kept) and the camera looking along +y.
    section_half_width_m: slab half width, m; None = the largest ball radius.
    camera: "iso" or "side" (side = looking along +y, parallel projection); section
        mode always uses the side camera.
    background: colour name or hex string.
    show_mould: draw the "mould" and "base" walls (translucent).
    mould_opacity: their opacity, 0..1.
    clim: fixed (min, max) of the colour bar for the continuous quantities (in the bar's
        units); None = this frame's range.  Useful to keep a movie's colours steady.
    """

    window_size: tuple[int, int] = (800, 600)
    color_by: str = "size_class"
    cmap: str = "viridis"
    section: bool = False
    section_half_width_m: float | None = None
    camera: str = "iso"
    background: str = "white"
    show_mould: bool = True
    mould_opacity: float = 0.15
    clim: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        ws = self.window_size
        if (
            not isinstance(ws, (tuple, list)) or len(ws) != 2
            or not all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v > 0 for v in ws)
        ):
            raise ValueError(f"RenderOptions.window_size must be (width, height) positive ints, got {ws!r}")
        object.__setattr__(self, "window_size", (int(ws[0]), int(ws[1])))
        if self.color_by not in COLOR_BY_CHOICES:
            raise ValueError(f"RenderOptions.color_by must be one of {COLOR_BY_CHOICES}, got {self.color_by!r}")
        if self.camera not in CAMERA_CHOICES:
            raise ValueError(f"RenderOptions.camera must be one of {CAMERA_CHOICES}, got {self.camera!r}")
        if not isinstance(self.cmap, str) or not self.cmap:
            raise ValueError(f"RenderOptions.cmap must be a matplotlib colormap name, got {self.cmap!r}")
        import matplotlib
        import matplotlib.colors

        if self.cmap not in matplotlib.colormaps:
            raise ValueError(
                f"RenderOptions.cmap must be a matplotlib colormap name (e.g. 'viridis', "
                f"'plasma', 'tab10'), got {self.cmap!r}"
            )
        if not matplotlib.colors.is_color_like(self.background):
            raise ValueError(f"RenderOptions.background must be a colour name or hex string, got {self.background!r}")
        for name in ("section", "show_mould"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"RenderOptions.{name} must be True or False, got {getattr(self, name)!r}")
        hw = self.section_half_width_m
        if hw is not None and not (isinstance(hw, (int, float)) and math.isfinite(hw) and hw > 0):
            raise ValueError(f"RenderOptions.section_half_width_m must be None or a positive length in m, got {hw!r}")
        op = self.mould_opacity
        if not (isinstance(op, (int, float)) and 0.0 <= op <= 1.0):
            raise ValueError(f"RenderOptions.mould_opacity must be a number in [0, 1], got {op!r}")
        if self.clim is not None:
            c = self.clim
            if not (isinstance(c, (tuple, list)) and len(c) == 2 and float(c[0]) < float(c[1])):
                raise ValueError(f"RenderOptions.clim must be None or (min, max) with min < max, got {c!r}")
            object.__setattr__(self, "clim", (float(c[0]), float(c[1])))


# --------------------------------------------------------------------------- helpers


def _atomic_write(path: str | os.PathLike, write: Callable[[str], None]) -> Path:
    """Write ``path`` atomically (see :func:`taichi_cbr.io.files.write_atomically`)."""
    return write_atomically(path, write)


def _wall_mesh(pv, vertices: np.ndarray):
    """Triangle PolyData from (F,3,3) facet corners, m (copied: never shares snapshot memory)."""
    points = np.array(vertices, dtype=float).reshape(-1, 3)
    n = len(vertices)
    faces = np.column_stack([np.full(n, 3), np.arange(3 * n).reshape(n, 3)]).ravel()
    return pv.PolyData(points, faces=faces)


def _ball_scalars(snapshot: Mapping[str, Any], options: RenderOptions, reference_positions):
    """(values per ball, colour-bar title) for ``options.color_by``."""
    pos = np.asarray(snapshot["ball_position"], dtype=float)
    if options.color_by == "size_class":
        return np.asarray(snapshot["ball_class"], dtype=float), "size class"
    if options.color_by == "displacement":
        if reference_positions is None:
            raise ValueError("color_by='displacement' needs reference_positions (N,3), m")
        ref = np.asarray(reference_positions, dtype=float)
        if ref.shape != pos.shape:
            raise ValueError(f"reference_positions has shape {ref.shape}, ball_position has {pos.shape}")
        return 1000.0 * np.linalg.norm(pos - ref, axis=1), "displacement (mm)"
    if options.color_by == "speed":
        return np.linalg.norm(np.asarray(snapshot["ball_velocity"], dtype=float), axis=1), "speed (m/s)"
    return np.asarray(snapshot["ball_contact_force_magnitude"], dtype=float).copy(), "contact force (N)"


def _text_color(background: str) -> str:
    import matplotlib.colors

    r, g, b = matplotlib.colors.to_rgb(background)
    return "black" if 0.299 * r + 0.587 * g + 0.114 * b > 0.5 else "white"


# --------------------------------------------------------------------------- frames


def render_frame(
    snapshot: Mapping[str, Any],
    options: RenderOptions = RenderOptions(),
    *,
    caption: str = "",
    reference_positions: np.ndarray | None = None,
    path: str | os.PathLike | None = None,
) -> np.ndarray:
    """Render one snapshot and return the image, (H, W, 3) uint8.

    Balls are drawn as spheres of their true radius, coloured by ``options.color_by``
    with a colour bar; "mould"/"base" walls translucent, other walls (plate, surcharge,
    indenter) solid.  ``reference_positions`` (N,3), m, is needed for displacement
    colouring.  ``caption`` is written in the upper-left corner.  If ``path`` is given
    the image is also written there as PNG (atomically).  The snapshot is not modified.
    Raises :class:`RenderingUnavailable` when off-screen rendering does not work.
    """
    pv = _pyvista()
    fg = _text_color(options.background)

    pos = np.array(snapshot["ball_position"], dtype=float).reshape(-1, 3)
    radius = np.array(snapshot["ball_radius"], dtype=float).reshape(-1)
    values, bar_title = _ball_scalars(snapshot, options, reference_positions) if len(pos) else (np.zeros(0), "")
    facets = np.asarray(snapshot.get("facet_vertices", np.zeros((0, 3, 3))), dtype=float).reshape(-1, 3, 3)
    facet_body = np.asarray(snapshot.get("facet_body", np.zeros(0, dtype=int)), dtype=int).reshape(-1)
    roles = list(snapshot.get("body_roles", []))

    # Mould axis and the bounds the camera fits: mould/base walls, else all walls, else balls.
    facet_roles = np.array([roles[b] if 0 <= b < len(roles) else "" for b in facet_body], dtype=object)
    is_mould = np.isin(facet_roles, MOULD_ROLES) if len(facets) else np.zeros(0, dtype=bool)
    if is_mould.any():
        fit = facets[is_mould].reshape(-1, 3)
    elif len(facets):
        fit = facets.reshape(-1, 3)
    elif len(pos):
        fit = np.vstack([pos - radius[:, None], pos + radius[:, None]])
    else:
        fit = np.zeros((1, 3))
    lo, hi = fit.min(axis=0), fit.max(axis=0)
    bounds = (lo[0], hi[0], lo[1], hi[1], lo[2], hi[2])
    y_axis = 0.5 * (lo[1] + hi[1])

    if options.section and len(pos):
        half = options.section_half_width_m or float(radius.max())
        keep = np.abs(pos[:, 1] - y_axis) < half
        pos, radius, values = pos[keep], radius[keep], values[keep]

    plotter = pv.Plotter(off_screen=True, window_size=list(options.window_size))
    try:
        plotter.set_background(options.background)

        # Walls, one mesh per body.
        for body in np.unique(facet_body):
            role = roles[body] if 0 <= body < len(roles) else ""
            if role in MOULD_ROLES and not options.show_mould:
                continue
            mesh = _wall_mesh(pv, facets[facet_body == body])
            if options.section:  # keep the back half (the camera is on the -y side)
                mesh = mesh.clip(normal=(0, 1, 0), origin=(0, y_axis, 0), invert=False)
                if mesh.n_points == 0:
                    continue
            if role in MOULD_ROLES:
                plotter.add_mesh(mesh, color=MOULD_COLOR, opacity=options.mould_opacity)
            else:
                plotter.add_mesh(mesh, color=ROLE_COLORS.get(role, OTHER_WALL_COLOR))

        # Balls: one glyph filter over all centres; unit sphere scaled by the radius.
        if len(pos):
            centres = pv.PolyData(pos)
            centres["radius"] = radius
            centres["value"] = values
            sphere = pv.Sphere(radius=1.0, theta_resolution=SPHERE_RESOLUTION, phi_resolution=SPHERE_RESOLUTION)
            balls = centres.glyph(scale="radius", geom=sphere, orient=False)
            bar = dict(title=bar_title, color=fg, vertical=True, position_x=0.86, position_y=0.08,
                       width=0.06, height=0.76, title_font_size=14, label_font_size=12)
            if options.color_by == "size_class":
                n_classes = int(np.max(np.asarray(snapshot["ball_class"]))) + 1
                bar.update(n_labels=0, fmt="%.0f")
                plotter.add_mesh(
                    balls, scalars="value", cmap=options.cmap, n_colors=n_classes,
                    clim=(-0.5, n_classes - 0.5), annotations={i: str(i) for i in range(n_classes)},
                    interpolation="gouraud", scalar_bar_args=bar,
                )
            else:
                clim = options.clim
                if clim is None:
                    vmin, vmax = float(values.min()), float(values.max())
                    clim = (vmin, vmax) if vmax > vmin else (vmin, vmin + 1e-12 + abs(vmin) * 1e-6)
                plotter.add_mesh(balls, scalars="value", cmap=options.cmap, clim=clim,
                                 interpolation="gouraud", scalar_bar_args=bar)

        for bar_actor in plotter.scalar_bars.values():
            bar_actor.SetVerticalTitleSeparation(8)
        if caption:
            text = plotter.add_text(caption, position="upper_left", font_size=12, color=fg)
            text.GetTextProperty().SetBackgroundColor(pv.Color(options.background).float_rgb)
            text.GetTextProperty().SetBackgroundOpacity(0.7)

        # Camera: fit the mould, view up +z.
        centre = np.array([(bounds[0] + bounds[1]) / 2, (bounds[2] + bounds[3]) / 2, (bounds[4] + bounds[5]) / 2])
        side = options.section or options.camera == "side"
        direction = np.array([0.0, -1.0, 0.0]) if side else np.array([1.0, -1.0, 0.8]) / math.sqrt(2.64)
        size = max(float(np.linalg.norm(hi - lo)), 1e-6)
        plotter.camera.focal_point = tuple(centre)
        plotter.camera.position = tuple(centre + 3.0 * size * direction)
        plotter.camera.up = (0.0, 0.0, 1.0)
        if side:
            plotter.enable_parallel_projection()
        plotter.reset_camera(bounds=bounds)
        plotter.camera.zoom(1.15 if side else 1.05)

        plotter.render()
        image = np.array(plotter.screenshot(return_img=True), dtype=np.uint8)[..., :3]
    finally:
        plotter.close()

    if path is not None:
        import imageio.v3 as iio

        _atomic_write(path, lambda tmp: iio.imwrite(tmp, image, extension=".png"))
    return image


def write_gif(frames: list[np.ndarray], path: str | os.PathLike, fps: float = 8) -> Path:
    """Write frames ((H, W, 3) uint8, all the same size) as a GIF looping forever, atomically.

    ``fps``: frames per second.  Returns the path.
    """
    import imageio.v3 as iio

    if len(frames) == 0:
        raise ValueError("write_gif needs at least one frame")
    if fps <= 0:
        raise ValueError(f"fps must be positive, got {fps!r}")
    shapes = {np.shape(f) for f in frames}
    if len(shapes) != 1:
        raise ValueError(f"all frames must have the same shape, got {sorted(shapes)}")
    stack = np.stack([np.asarray(f, dtype=np.uint8) for f in frames])
    duration_ms = 1000.0 / fps
    return _atomic_write(
        path, lambda tmp: iio.imwrite(tmp, stack, extension=".gif", duration=duration_ms, loop=0)
    )


# --------------------------------------------------------------------------- observer


@dataclass
class _Movie:
    interval_s: float
    frames: list = field(default_factory=list)
    last_time: float | None = None
    last_stage: str | None = None
    reference: np.ndarray | None = None


class SnapshotObserver:
    """Collects movie frames while the simulation runs, at most one per ``interval_s``.

    The stages call :meth:`observe` as often as they like; a frame is rendered (and only
    then the snapshot taken) when the simulated time has advanced by ``interval_s``, s,
    since that movie's last frame, or the stage name changed.  When a movie reaches
    ``max_frames_per_movie`` every other frame is dropped and its interval doubled, so a
    movie always spans its whole stage.  Frames are kept in memory (about 1.4 MB per
    800x600 frame) until :meth:`finish` writes ``<movie>.gif`` files into ``out_dir``.

    ``frames_rendered`` and ``render_seconds_total`` (wall-clock s spent rendering,
    stills included) let a run summary report the time per frame.  With
    ``enabled=False`` every method is a no-op.
    """

    def __init__(
        self,
        out_dir: str | os.PathLike,
        interval_s: float,
        options: RenderOptions = RenderOptions(),
        enabled: bool = True,
        max_frames_per_movie: int = 200,
        fps: float = 8,
    ) -> None:
        if not interval_s > 0:
            raise ValueError(f"interval_s must be a positive simulated time in s, got {interval_s!r}")
        if max_frames_per_movie < 2:
            raise ValueError(f"max_frames_per_movie must be at least 2, got {max_frames_per_movie!r}")
        self.out_dir = Path(out_dir)
        self.interval_s = float(interval_s)
        self.options = options
        self.enabled = bool(enabled)
        self.max_frames_per_movie = int(max_frames_per_movie)
        self.fps = fps
        self.frames_rendered = 0
        self.render_seconds_total = 0.0
        self._movies: dict[str, _Movie] = {}

    def balls_replaced(self, renumbering) -> None:
        """The ball ids changed (:class:`~taichi_cbr.engine.snapshot.BallRenumbering`): carry each
        movie's reference positions over (a fragment inherits its parent's displacement)."""
        for movie in self._movies.values():
            if movie.reference is not None:
                movie.reference = renumbering.carry_positions(movie.reference)

    def frames_kept(self) -> dict[str, int]:
        """Frames each movie holds now (a long movie is thinned to every other frame), by name."""
        return {name: len(m.frames) for name, m in self._movies.items()}

    @property
    def seconds_per_frame(self) -> float:
        """Mean wall-clock render time per frame, s (0 before the first frame)."""
        return self.render_seconds_total / self.frames_rendered if self.frames_rendered else 0.0

    def _render(self, snapshot, options, caption, reference_positions, path=None) -> np.ndarray:
        t0 = time.perf_counter()
        image = render_frame(snapshot, options, caption=caption,
                             reference_positions=reference_positions, path=path)
        self.render_seconds_total += time.perf_counter() - t0
        self.frames_rendered += 1
        return image

    def observe(
        self,
        stage: str,
        sim_time_s: float,
        snapshot_fn: Callable[[], Mapping[str, Any]],
        caption: str = "",
        movie: str | None = None,
        reference_positions: np.ndarray | None = None,
    ) -> bool:
        """Render a frame of ``movie`` (default: the stage name) if one is due; True if it did.

        ``sim_time_s``: simulated time, s.  ``snapshot_fn()`` is called only when a frame
        is due.  For displacement colouring the reference positions default to the
        movie's first snapshot.
        """
        if not self.enabled:
            return False
        name = movie or stage
        m = self._movies.setdefault(name, _Movie(self.interval_s))
        due = (
            m.last_time is None
            or stage != m.last_stage
            or sim_time_s - m.last_time >= m.interval_s * (1 - 1e-9)
        )
        if not due:
            return False
        snapshot = snapshot_fn()
        if m.reference is None:
            m.reference = np.array(snapshot["ball_position"], dtype=float)
        ref = reference_positions if reference_positions is not None else m.reference
        if self.options.color_by != "displacement":
            ref = None
        m.frames.append(self._render(snapshot, self.options, caption, ref))
        m.last_time, m.last_stage = float(sim_time_s), stage
        if len(m.frames) >= self.max_frames_per_movie:
            m.frames = m.frames[::2]
            m.interval_s *= 2
        return True

    def still(
        self,
        name: str,
        snapshot: Mapping[str, Any],
        options: RenderOptions | None = None,
        caption: str = "",
        reference_positions: np.ndarray | None = None,
    ) -> Path | None:
        """Write ``out_dir/<name>.png`` (options default to the observer's); return its path."""
        if not self.enabled:
            return None
        path = self.out_dir / (name if name.endswith(".png") else f"{name}.png")
        self._render(snapshot, options or self.options, caption, reference_positions, path=path)
        return path

    def finish(self) -> list[Path]:
        """Write ``out_dir/<movie>.gif`` for every movie with frames; return the paths."""
        if not self.enabled:
            return []
        paths = []
        for name, m in self._movies.items():
            if m.frames:
                paths.append(write_gif(m.frames, self.out_dir / f"{name}.gif", fps=self.fps))
        self._movies.clear()
        return paths


# --------------------------------------------------------------------------- checkpoints


def render_checkpoint(
    snapshot: Mapping[str, Any], out_dir: str | os.PathLike, options: RenderOptions | None = None
) -> list[Path]:
    """Write ``specimen.png`` (iso view) and ``section.png`` (section, by size class) into ``out_dir``.

    ``options`` (default :class:`RenderOptions`) sets size, colours etc.; a displacement
    colouring, which has no reference here, falls back to size class.  Returns the paths.
    """
    base = options or RenderOptions()
    if base.color_by == "displacement":
        base = replace(base, color_by="size_class")
    out = Path(out_dir)
    caption = f"t = {float(snapshot.get('time', 0.0)):.3f} s"
    specimen = out / "specimen.png"
    section = out / "section.png"
    render_frame(snapshot, replace(base, camera="iso", section=False), caption=caption, path=specimen)
    render_frame(snapshot, replace(base, color_by="size_class", section=True, camera="side"),
                 caption=f"section · {caption}", path=section)
    return [specimen, section]
