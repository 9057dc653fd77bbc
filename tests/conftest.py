import os

os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")


def make_snapshot(n=3, m=1, n_facets=2, bodies=8):
    """A complete, valid snapshot dict of ``n`` balls built by hand (no Taichi): what
    Simulation.snapshot() returns, for tests of checkpoint files."""
    import numpy as np

    rng = np.random.default_rng(0)
    return {
        "format": "taichi_cbr.snapshot/1", "time": 0.0, "step": 0, "dt": None,
        "ball_position": rng.random((n, 3)), "ball_velocity": np.zeros((n, 3)),
        "ball_angular_velocity": np.zeros((n, 3)), "ball_radius": np.full(n, 0.005),
        "ball_mass": np.full(n, 0.01), "ball_inertia": np.full(n, 1e-7), "ball_kn": np.full(n, 1e7),
        "ball_ks": np.full(n, 1e7), "ball_friction": np.full(n, 0.5), "ball_class": np.zeros(n, dtype=np.int32),
        "ball_contact_force_magnitude": np.zeros(n), "wall_contact_shear": np.zeros((n, bodies, 3)),
        "contact_pairs": np.array([[0, 1]] * m, dtype=np.int32).reshape(m, 2),
        "contact_shear_force": np.zeros((m, 3)), "contact_normal_force": np.zeros((m, 3)),
        "facet_vertices": rng.random((n_facets, 3, 3)), "facet_body": np.zeros(n_facets, dtype=np.int32),
        "body_roles": ["base"] + [""] * (bodies - 1), "body_kn": np.full(bodies, 1e10),
        "body_ks": np.full(bodies, 1e10), "body_friction": np.full(bodies, 0.7),
        "body_velocity": np.zeros((bodies, 3)), "body_force": np.zeros((bodies, 3)),
        "gravity": np.array([0.0, 0.0, -9.8]),
    }


def cli_error_line(capsys, argv, no_output: bool = False):
    """Run the CLI on ``argv``; it must exit 2 with a single 'taichi-cbr: error:' line on stderr and no
    traceback (``no_output``: and nothing on stdout). Returns the line."""
    from taichi_cbr.cli import main

    assert main(argv) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("taichi-cbr: error: ")
    assert "Traceback" not in captured.err and "Traceback" not in captured.out
    if no_output:
        assert captured.out == "", captured.out
    return lines[0]
