"""benchmarks/make_start_states.py: the settle benchmark's start states come from a seed."""

import sys
from pathlib import Path

import numpy as np
import pytest

BENCHMARKS = Path(__file__).resolve().parent.parent / "benchmarks"
sys.path.insert(0, str(BENCHMARKS))

import make_start_states as mss  # noqa: E402


def test_settle_state_is_a_function_of_the_seed(tmp_path):
    a = mss.start_state_path("settle", 1000, out=tmp_path / "a")
    b = mss.start_state_path("settle", 1000, out=tmp_path / "b")
    assert a.name == "settle_1000_cyl.txt"
    assert a.read_bytes() == b.read_bytes()
    other = mss.start_state_path("settle", 1000, 7, out=tmp_path / "a")
    assert other.name == "settle_1000_cyl_seed7.txt" and other.read_bytes() != a.read_bytes()

    data = np.loadtxt(a, comments="#")
    assert data.shape == (1000, 4)
    pos, r = data[:, :3], data[:, 3]
    assert np.all((r >= 3e-3) & (r <= 4e-3))
    assert np.all(np.hypot(pos[:, 0], pos[:, 1]) + r <= mss.CYLINDER_RADIUS_M + 1e-9)
    assert np.all(pos[:, 2] - r >= -1e-9)
    gap = np.linalg.norm(pos[:, None] - pos[None], axis=2) - (r[:, None] + r[None])
    np.fill_diagonal(gap, 1.0)
    assert gap.min() >= -1e-9  # no overlap (up to the file's 10 digits)


@pytest.mark.parametrize("kind", ["bed", "nonsense"])
def test_bed_of_a_few_balls_settles(tmp_path, kind):
    if kind == "nonsense":
        with pytest.raises(ValueError, match="kind must be"):
            mss.start_state_path(kind, 30, out=tmp_path)
        return
    bed = mss.start_state_path("bed", 30, out=tmp_path, threads=1)
    assert bed.name == "bed_30_cyl.txt" and (tmp_path / "settle_30_cyl.txt").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bed_30_cyl.txt", "settle_30_cyl.txt"]  # no leftovers
    start = np.loadtxt(tmp_path / "settle_30_cyl.txt", comments="#")
    data = np.loadtxt(bed, comments="#")
    np.testing.assert_array_equal(data[:, 3], start[:, 3])  # the same balls, in the same order
    # 30 balls cover a small part of the floor: they end on it (the highest at most on another)
    assert np.median(data[:, 2]) <= 4e-3 + 1e-6 and data[:, 2].max() < 12e-3 < start[:, 2].max()
    assert bed.read_text().startswith("# bed-30 cyl from settle_30_cyl.txt: ")
