"""Fast checks of scripts/bootstrap.sh and .ci/run (no set-up work is done)."""

import os
import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
BOOTSTRAP = REPO / "scripts" / "bootstrap.sh"
CI_RUN = REPO / ".ci" / "run"

pytestmark = pytest.mark.skipif(shutil.which("bash") is None, reason="bash not available")


def _bash(*args, timeout=30):
    return subprocess.run(
        ["bash", *args], cwd=REPO, capture_output=True, text=True, timeout=timeout
    )


def test_bootstrap_syntax():
    res = _bash("-n", str(BOOTSTRAP))
    assert res.returncode == 0, res.stderr


@pytest.mark.parametrize("argv", [["nonsense"], []])
def test_bootstrap_unknown_job_is_usage_error(argv, tmp_path):
    # The job name is checked before any set-up, so this must be instant and
    # must not create the venv it is pointed at.
    venv = tmp_path / "venv"
    res = subprocess.run(
        ["bash", str(BOOTSTRAP), *argv],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=10,
        env={**os.environ, "TAICHI_CBR_VENV": str(venv)},
    )
    assert res.returncode == 2, (res.stdout, res.stderr)
    assert "usage:" in res.stderr
    for job in ("setup", "test", "demo"):
        assert job in res.stderr
    assert not venv.exists()


def test_ci_run_calls_readme_test_command():
    text = CI_RUN.read_text()
    assert "exec bash scripts/bootstrap.sh test" in text
    assert os.access(CI_RUN, os.X_OK)
    res = _bash("-n", str(CI_RUN))
    assert res.returncode == 0, res.stderr


def test_bootstrap_installs_the_pinned_versions():
    """The fresh clone gets the versions the README's figures were made with (on Python 3.11)."""
    constraints = (REPO / "scripts" / "constraints.txt").read_text()
    pins = {line.split("==")[0].lower(): line for line in constraints.splitlines()
            if "==" in line and not line.startswith("#")}
    for name in ("taichi", "numpy", "pyvista", "vtk", "matplotlib"):
        assert name in pins and 'python_version == "3.11"' in pins[name], name
    text = BOOTSTRAP.read_text()
    assert 'CONSTRAINTS="scripts/constraints.txt"' in text and '-c "$CONSTRAINTS"' in text
