"""Interrupted runs (SIGINT = Ctrl-C, SIGKILL) at the stages that write files, then a rerun: the
folder is consistent afterwards (one run id in every file, no temporary file, no output of another
configuration beside the new ones) and the rerun says that it resumed.

Tiny runs at 50 mm/s on one thread (about 10 s each on a quiet machine)."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from taichi_cbr.io.checkpoint import load_checkpoint
from taichi_cbr.lab.recording import read_recording
from taichi_cbr.io.run_folder import MANIFEST, read_manifest

REPO_ROOT = Path(__file__).resolve().parents[1]
RUN = ["run", "--specimen", "single-9.5", "--preset", "tiny", "--porosity", "0.55", "--speed", "50", "--threads", "1",
       "--no-snapshots", "--quiet"]


def command(out, *extra):
    return [sys.executable, "-m", "taichi_cbr", *RUN, "--out", str(out), *extra]


def env():
    return dict(os.environ, PYTHONPATH=str(REPO_ROOT), TI_SKIP_VERSION_CHECK="ON")


def run(out, *extra):
    proc = subprocess.run(command(out, *extra), capture_output=True, text=True, env=env(), timeout=900)
    assert "Traceback" not in proc.stderr, proc.stderr
    return proc


def _mtime(path):
    try:
        return path.stat().st_mtime_ns
    except FileNotFoundError:
        return None


def interrupt(out, trigger, sig, *extra):
    """Start a run, send ``sig`` as soon as ``out/trigger`` is written (appears, or is replaced);
    returns the finished process."""
    path = Path(out) / trigger
    before = _mtime(path)
    proc = subprocess.Popen(command(out, *extra), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env(),
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 900
    while _mtime(path) in (None, before):
        assert proc.poll() is None, f"the run ended before {trigger} appeared: {proc.communicate()}"
        assert time.monotonic() < deadline
        time.sleep(0.005)
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=900)
    proc.stdout_text, proc.stderr_text = stdout, stderr
    return proc


def data_rows(path):
    return [line for line in Path(path).read_text().splitlines() if not line.startswith("#")]


def assert_consistent(out):
    """One run id in the manifest and in every output; no temporary file."""
    out = Path(out)
    run_id = read_manifest(out)["run_id"]
    names = sorted(p.name for p in out.iterdir())
    assert not [n for n in names if n.endswith(".tmp") or n.startswith(".") or n.count(".") > 1], names
    for p in out.glob("*.npz"):
        assert load_checkpoint(p)[1]["run_id"] == run_id, p
    if (out / "curve.csv").exists():
        assert read_recording(out / "curve.csv").comments["run_id"] == run_id
    if (out / "result.json").exists():
        assert json.loads((out / "result.json").read_text())["run"]["run_id"] == run_id
    return run_id


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted run."""
    out = tmp_path_factory.mktemp("reference") / "run"
    proc = run(out)
    assert proc.returncode == 0, proc.stderr
    return out


def test_ctrl_c_after_a_layer_checkpoint_then_the_rerun_resumes(tmp_path, reference):
    out = tmp_path / "run"
    proc = interrupt(out, "forming_layer1.npz", signal.SIGINT)
    assert proc.returncode == 130
    err = proc.stderr_text.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("taichi-cbr: interrupted (Ctrl-C). The finished layers are kept (")
    assert "forming_layer1.npz" in err[0] and "run the same command again to resume" in err[0]
    assert "Traceback" not in proc.stderr_text
    assert not (out / "result.json").exists() and (out / MANIFEST).exists()
    first_id = assert_consistent(out)
    again = run(out)
    assert again.returncode == 0, again.stderr
    assert "resumed: layer" in again.stdout and "forming goes on with layer" in again.stdout
    result = json.loads((out / "result.json").read_text())
    assert result["forming"]["resumed_from_layer"] >= 1
    assert result["notes"][0].startswith("resumed: an earlier attempt of this run was interrupted")
    assert result["run"] == {**result["run"], "run_id": first_id, "resumed": True, "attempt": 2}
    assert assert_consistent(out) == first_id
    # the resumed run is the uninterrupted one, to the last digit
    assert data_rows(out / "curve.csv") == data_rows(reference / "curve.csv")


def test_sigkill_and_ctrl_c_during_the_outputs_of_another_configuration(tmp_path, reference):
    """A finished run A in the folder; run B (other friction) killed while it writes its outputs, then
    interrupted there again, then finished: A's files are moved aside, never mixed with B's."""
    import shutil

    out = tmp_path / "run"
    shutil.copytree(reference, out)
    a_id = read_manifest(out)["run_id"]
    killed = interrupt(out, "curve.csv", signal.SIGKILL, "--friction", "0.3")
    assert killed.returncode == -signal.SIGKILL
    aside = out / "superseded" / a_id
    assert (aside / "result.json").exists() and (aside / "curve.png").exists()  # A kept, whole
    assert json.loads((aside / "result.json").read_text())["run"]["run_id"] == a_id
    assert not (out / "result.json").exists()  # B did not finish: no summary
    assert read_manifest(out)["run_id"] != a_id
    # what a kill in the middle of a write leaves: the rerun must clean it
    (out / "curve.png.k1ll3d00.png").write_bytes(b"half a picture")
    stopped = interrupt(out, "curve.csv", signal.SIGINT, "--friction", "0.3")
    assert stopped.returncode in (130, 0)  # 0 if it finished before the signal arrived
    if stopped.returncode == 130:
        assert "The formed specimen is kept" in stopped.stderr_text and "Traceback" not in stopped.stderr_text
    done = run(out, "--friction", "0.3")
    assert done.returncode == 0, done.stderr
    assert "resumed: layers 1-3" in done.stdout and "forming is complete" in done.stdout
    b_id = assert_consistent(out)
    assert b_id != a_id
    result = json.loads((out / "result.json").read_text())
    assert result["parameters"]["micro"]["ball_friction"] == 0.3 and result["run"]["attempt"] == 3
    assert sorted(p.name for p in (out / "superseded").iterdir()) == [a_id]


def test_a_ctrl_c_swallowed_by_a_library_is_raised_again():
    """A SIGINT whose KeyboardInterrupt a library catches (as one during taichi's start-up was, once
    in about fifteen tries at 1.05 s) is raised again at the next check (engine.runtime after ti.init)."""
    import signal

    from taichi_cbr.core import interrupts

    previous = signal.getsignal(signal.SIGINT)
    try:
        interrupts.install()
        try:  # a library that catches everything
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(1000):
                pass
        except KeyboardInterrupt:
            pass
        with pytest.raises(KeyboardInterrupt):
            interrupts.raise_if_swallowed()
        interrupts.raise_if_swallowed()  # raised once: nothing pending any more
    finally:
        signal.signal(signal.SIGINT, previous)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        interrupts._STATE["installed"] = False


def test_a_sigterm_takes_the_ctrl_c_path():
    """SIGTERM raises Terminated, a KeyboardInterrupt: the pool is stopped and what is finished
    kept, as for Ctrl-C (the default action would leave a pool's workers running)."""
    import signal

    from taichi_cbr.core import interrupts

    previous = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    try:
        interrupts.install()
        with pytest.raises(interrupts.Terminated):
            os.kill(os.getpid(), signal.SIGTERM)
            for _ in range(100000):
                pass
        assert issubclass(interrupts.Terminated, KeyboardInterrupt)
    finally:
        signal.signal(signal.SIGINT, previous[0])
        signal.signal(signal.SIGTERM, previous[1])
        interrupts._STATE["installed"] = False
