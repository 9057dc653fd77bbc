"""Force chains under the CBR piston at 2.5 and 5 mm, from a run's exports (pandas + PyVista).

    taichi-cbr run --specimen single-9.5 --preset tiny --export vtk --snapshot-interval 0.05 --out runs/chains
    python examples/force_chains.py runs/chains [--depths 2.5 5] [--out force_chains.png]

Notebook-style: each ``# %%`` cell can be run on its own in an editor that knows cells. Reads

* ``steps.csv`` (pandas): the per-step record, to turn the frames' simulated times into depths,
* ``vtk/penetration.pvd`` (PyVista): for the frames nearest each depth, the contact lines
  (``normal_force_magnitude``, N) and the walls,

and draws, side by side, the contact network in a vertical slab through the piston axis
(tubes whose radius and colour grow with the force, the same scale in both panels), the
balls of the slab (faint) and the piston and surcharge ring cut at the slab. By default the
tubes show each contact's *increase* of normal force since the first frame of the
penetration (contacts matched by their ball pair or ball-wall pair with a pandas merge): the
chains that carry the piston load, not the specimen's own weight (large with the mass
scaling of the tiny and fast presets); ``--absolute`` draws the full normal force. Writes
``force_chains.png`` into RUN_DIR (off-screen, through OSMesa like ``taichi_cbr.io.render``)
and prints a small table of the chains under the piston. The snapshot interval sets how
close a frame comes to each depth: at the tiny preset's default 6 mm/s, 0.05 s is 0.3 mm.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

if sys.platform.startswith("linux") and not os.environ.get("VTK_DEFAULT_OPENGL_WINDOW"):
    os.environ["VTK_DEFAULT_OPENGL_WINDOW"] = "vtkOSOpenGLRenderWindow"  # OSMesa, no display needed

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import pandas as pd  # noqa: E402
import pyvista as pv  # noqa: E402

WALL_COLORS = {"indenter": "#b03a2e", "surcharge": "#c8963e"}


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run_dir", type=Path, help="output folder of 'taichi-cbr run ... --export vtk'")
    p.add_argument("--depths", type=float, nargs="+", default=[2.5, 5.0], metavar="MM", help="penetration depths")
    p.add_argument("--slab", type=float, default=None, metavar="MM",
                   help="half width of the vertical slab through the axis (default: one mean ball diameter)")
    p.add_argument("--absolute", action="store_true",
                   help="draw the normal force itself, not its increase since the start of the penetration")
    p.add_argument("--out", type=Path, default=None, help="PNG to write (default RUN_DIR/force_chains.png)")
    p.add_argument("--size", default="1400x760", help="image size WIDTHxHEIGHT, px")
    return p.parse_args(argv)


# %% load: the per-step table (pandas) and the frames of the penetration (PyVista)
def load(run_dir: Path):
    steps = pd.read_csv(run_dir / "steps.csv")
    reader = pv.get_reader(run_dir / "vtk" / "penetration.pvd")
    times = np.asarray(reader.time_values)
    # frames before the first penetration step (the surcharge frame) have no depth yet
    depth = np.where(times >= steps["time_s"].iloc[0],
                     np.interp(times, steps["time_s"], steps["depth_mm"]), np.nan)
    frames = pd.DataFrame({"time_s": times, "depth_mm": depth,
                           "force_kN": np.interp(times, steps["time_s"], steps["force_kN"])})
    return steps, reader, frames


def read_frame(reader, index: int) -> dict:
    reader.set_active_time_point(index)
    blocks = reader.read()
    out = {"walls": {}}
    for block in blocks:
        kind = str(block.field_data["role"][0]) if "role" in block.field_data else None
        if kind is not None:
            out["walls"][kind] = block
        elif "radius" in block.point_data:
            out["balls"] = block
        else:
            out["contacts"] = block
    return out


# %% the contact network of one frame as a table (pandas) and as tubes (PyVista)
def contact_frame(contacts: pv.PolyData) -> pd.DataFrame:
    ends = contacts.lines.reshape(-1, 3)[:, 1:]
    a, b = contacts.points[ends[:, 0]], contacts.points[ends[:, 1]]
    df = pd.DataFrame({k: contacts.cell_data[k] for k in ("kind", "ball_i", "ball_j", "body", "normal_force_magnitude")})
    df = df.rename(columns={"normal_force_magnitude": "fn_N"})
    df[["xa", "ya", "za"]] = a
    df[["xb", "yb", "zb"]] = b
    return df


def with_increase(df: pd.DataFrame, base: pd.DataFrame) -> pd.DataFrame:
    """Add ``dfn_N``: normal force minus that of the same contact in ``base`` (0 there if new)."""
    key = ["kind", "ball_i", "ball_j", "body"]
    merged = df.merge(base[key + ["fn_N"]].rename(columns={"fn_N": "fn0_N"}), on=key, how="left")
    merged["dfn_N"] = merged["fn_N"] - merged["fn0_N"].fillna(0.0)
    return merged


def tubes(df: pd.DataFrame, column: str, fmax: float, rmax: float):
    """One tube per contact, radius and colour by ``column`` (radius ~ sqrt(F / fmax))."""
    n = len(df)
    pts = np.empty((2 * n, 3))
    pts[0::2] = df[["xa", "ya", "za"]].to_numpy()
    pts[1::2] = df[["xb", "yb", "zb"]].to_numpy()
    lines = np.column_stack([np.full(n, 2), np.arange(0, 2 * n, 2), np.arange(1, 2 * n, 2)]).ravel()
    mesh = pv.PolyData(pts, lines=lines)
    f = np.repeat(df[column].to_numpy(), 2)
    mesh.point_data["force"] = f
    mesh.point_data["tube_radius"] = rmax * np.sqrt(np.clip(f / fmax, 0.0, 1.0)) + 0.04 * rmax
    return mesh.tube(scalars="tube_radius", absolute=True, n_sides=10, capping=False)


def main(argv=None) -> int:
    args = parse_args(argv)
    from taichi_cbr.io.render import RenderingUnavailable, check_rendering_available

    try:
        check_rendering_available()
    except RenderingUnavailable as exc:
        print(f"force_chains: {exc}", file=sys.stderr)
        return 1
    pv.global_theme.multi_samples = 1
    steps, reader, frames = load(args.run_dir)

    # %% the frames nearest the requested depths
    picked = []
    for d in args.depths:
        k = int(np.nanargmin(np.abs(frames["depth_mm"] - d)))
        if abs(frames["depth_mm"][k] - d) > 0.5:
            print(f"force_chains: nearest frame to {d:g} mm is at {frames['depth_mm'][k]:.2f} mm; "
                  f"run with a smaller --snapshot-interval for closer frames")
        picked.append((d, k, read_frame(reader, k)))

    radius = np.concatenate([p[2]["balls"]["radius"] for p in picked])
    slab = (args.slab * 1e-3) if args.slab else 2.0 * float(np.mean(radius))
    start = int(np.nanargmin(frames["depth_mm"]))  # first frame of the penetration
    base = contact_frame(read_frame(reader, start)["contacts"])
    column, label = ("fn_N", "normal force (N)") if args.absolute else ("dfn_N", "normal force increase (N)")
    tables = []
    for d, k, fr in picked:
        df = with_increase(contact_frame(fr["contacts"]), base)
        mid_y = 0.5 * (df["ya"] + df["yb"])
        df = df[(np.abs(mid_y) < slab) & (df[column] > 0)].copy()
        df["target_mm"], df["depth_mm"] = d, frames["depth_mm"][k]
        tables.append(df)
    fmax = max([float(t[column].max()) for t in tables if len(t)] + [1e-9])

    # %% a small table: the chains under the piston (|x| < piston radius) against the rest
    ind = picked[0][2]["walls"].get("indenter")
    r_piston = float(np.max(np.abs(ind.points[:, 0]))) if ind is not None else 0.025
    summary = []
    for df in tables:
        under = np.abs(0.5 * (df["xa"] + df["xb"])) < r_piston
        summary.append({"depth_mm": df["depth_mm"].iloc[0], "contacts_drawn": len(df),
                        "under_piston": int(under.sum()),
                        f"mean_{column}_under": df.loc[under, column].mean(),
                        f"mean_{column}_elsewhere": df.loc[~under, column].mean(),
                        f"max_{column}": df[column].max()})
    print(pd.DataFrame(summary).to_string(index=False, float_format=lambda v: f"{v:.3g}"))

    # %% draw both frames side by side, the same force scale
    w, h = (int(v) for v in args.size.lower().split("x"))
    plotter = pv.Plotter(shape=(1, len(picked)), off_screen=True, window_size=(w, h), border=False)
    rmax = 0.45 * float(np.mean(radius))
    for col, ((d, k, fr), df) in enumerate(zip(picked, tables)):
        plotter.subplot(0, col)
        plotter.set_background("white")
        balls = fr["balls"]
        keep = np.abs(balls.points[:, 1]) < slab
        if keep.any():
            centres = pv.PolyData(balls.points[keep])
            centres["radius"] = balls["radius"][keep]
            spheres = centres.glyph(scale="radius", geom=pv.Sphere(radius=1.0, theta_resolution=12, phi_resolution=12),
                                    orient=False)
            plotter.add_mesh(spheres, color="#d0d4da", opacity=0.25)
        if len(df):
            plotter.add_mesh(tubes(df, column, fmax, rmax), scalars="force", cmap="inferno_r", clim=(0.0, fmax),
                             show_scalar_bar=(col == len(picked) - 1),
                             scalar_bar_args=dict(title=label, color="black", vertical=True,
                                                  position_x=0.86, position_y=0.15, height=0.7, width=0.05))
        for role, mesh in fr["walls"].items():
            if role in WALL_COLORS:
                cut = mesh.clip(normal=(0, 1, 0), origin=(0, 0, 0), invert=False)  # the back half
                if cut.n_points:
                    plotter.add_mesh(cut, color=WALL_COLORS[role], opacity=0.6)
            elif role in ("mould", "base"):
                plotter.add_mesh(mesh.slice(normal="y", origin=(0, 0, 0)), color="#6f7f8f", line_width=2)
        window = np.abs(steps["depth_mm"] - frames["depth_mm"][k]) <= 0.25
        plotter.add_text(f"depth {frames['depth_mm'][k]:.2f} mm (asked {d:g} mm)\nF = {frames['force_kN'][k] * 1e3:.1f} N "
                         f"(mean over +-0.25 mm: {steps.loc[window, 'force_kN'].mean() * 1e3:.1f} N)\n"
                         f"{len(df)} contacts drawn", position="upper_left", font_size=10, color="black")
        # side view of the specimen and the piston: base to a little above the piston's bottom
        lo = balls.points.min(axis=0) - float(balls["radius"].max())
        hi = balls.points.max(axis=0) + float(balls["radius"].max())
        if ind is not None:
            hi[2] = max(hi[2], float(fr["walls"]["indenter"].points[:, 2].min()) + 0.25 * (hi[2] - lo[2]))
        plotter.camera_position = "xz"
        plotter.enable_parallel_projection()
        plotter.reset_camera(bounds=(lo[0], hi[0], max(lo[1], -slab), min(hi[1], slab), lo[2], hi[2]))
        plotter.camera.zoom(1.1)
    out = args.out or (args.run_dir / "force_chains.png")
    plotter.render()
    plotter.screenshot(str(out))
    plotter.close()
    print(out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
