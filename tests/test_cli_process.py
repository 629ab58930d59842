"""What only a real process shows: kill -9 and Ctrl-C mid-run, a reader that goes away, exit
statuses as the shell sees them."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dkmp.cli import main
from dkmp.data import write_dataset
from dkmp.endpoint import TrainingConfig
from dkmp.policy import DKMPConfig, DKMPPolicy
from dkmp.synthetic import toy_dataset

SRC = str(Path(__file__).resolve().parents[1] / "src")
LANDMARKS = {
    "start": [0, 0, 0],
    "left": [-0.02, 0.05, 0.01],
    "right": [0.02, 0.05, 0.01],
    "next": [-0.01, 0.05, 0.01],
    "grasp": [0, 0.02, 0.015],
}
SLOW = ["--epochs", "1000000", "--quiet", "--threads", "1"]


def dkmp(*argv: str, **kwargs) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": SRC, "OMP_NUM_THREADS": "1"}
    return subprocess.Popen(
        [sys.executable, "-m", "dkmp.cli", *argv],
        env=env,
        stdout=kwargs.pop("stdout", subprocess.PIPE),
        stderr=subprocess.PIPE,
        text=True,
        **kwargs,
    )


def wait_for_temporary(directory: Path, proc: subprocess.Popen, timeout: float = 60) -> Path:
    """The first dkmp temporary that appears in ``directory`` (the run is under way)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        found = sorted(directory.glob(".*.dkmp-tmp"))
        if found:
            return found[0]
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    proc.kill()
    raise AssertionError(f"no temporary appeared in {directory}")


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    path = tmp_path_factory.mktemp("proc") / "data.h5"
    write_dataset(path, toy_dataset("phantom", 18, seed=0))
    return path


@pytest.mark.parametrize("command", ["demo", "train"])
def test_kill_9_leaves_nothing_at_the_target_and_the_next_run_cleans_up(
    command, data, tmp_path, capsys
):
    out = tmp_path / "out"
    args = ["--data", str(data)] if command == "train" else ["--demos", "12"]
    proc = dkmp(command, *args, "--out", str(out), *SLOW)
    tmp = wait_for_temporary(tmp_path, proc)
    time.sleep(0.3)  # well into the run
    proc.send_signal(signal.SIGKILL)
    proc.communicate()
    assert proc.returncode == -signal.SIGKILL
    assert not out.exists() and tmp.exists()  # the kill left its temporary, and only that

    # The next run (in this process: no second interpreter and torch to start) cleans up.
    fast = ["--data", str(data), "--epochs", "2", "--quiet", "--threads", "1"]
    assert main(["train", *fast, "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert err == f"dkmp train: removed a temporary of killed dkmp runs in {tmp_path}\n"
    assert not tmp.exists() and sorted(tmp_path.glob(".*")) == []
    assert (out / ".dkmp-manifest.json").is_file()


def test_ctrl_c_exits_130_and_removes_its_temporary(tmp_path):
    out = tmp_path / "out"
    proc = dkmp("demo", "--out", str(out), "--demos", "12", *SLOW)
    wait_for_temporary(tmp_path, proc)
    # Into the training (the whole run takes some 10 s), past the imports that follow the
    # temporary: once in CI an interrupt 0.3 s after it was lost and the demo ran to its end
    # (exit 0); we take it that it landed in a third-party import that caught it.
    time.sleep(1.5)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    # 130 from dkmp's handler; or the interpreter ends itself by SIGINT after that handler
    # returned 130, when the interrupt landed in code run by eval() of a string (numpy.f2py's
    # import, pulled in by scipy, does that): CPython 3.11 marks such a KeyboardInterrupt as
    # unhandled and re-raises SIGINT at exit whatever the status (its exit-by-SIGINT of
    # bpo-1054041; seen here about once in 20 runs). A shell shows 130 for both.
    assert proc.returncode in (130, -signal.SIGINT)
    assert err == "dkmp demo: interrupted\n"
    assert sorted(tmp_path.iterdir()) == []


def test_a_reader_that_goes_away_ends_the_command_quietly(tmp_path):
    ds = toy_dataset("phantom", 18, seed=0)
    policy = DKMPPolicy(DKMPConfig(training=TrainingConfig(max_epochs=2, progress=False)))
    policy.fit(ds.subset("train"), ds.subset("val")).save(tmp_path / "model")
    (tmp_path / "lm.json").write_text(json.dumps(LANDMARKS))
    read, write = os.pipe()
    proc = dkmp(
        "predict",
        "--model",
        str(tmp_path / "model"),
        "--landmarks",
        str(tmp_path / "lm.json"),
        "--n-steps",
        "5000",  # far more than a pipe holds
        stdout=write,
    )
    os.close(write)
    with os.fdopen(read, "rb") as reader:
        assert reader.read(10) == b'{"landmark'
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 1 and err == ""


def test_exit_statuses_seen_by_the_shell(tmp_path):
    proc = dkmp("train", "--data", str(tmp_path / "none.h5"), "--out", str(tmp_path / "m"))
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 1 and err.startswith("dkmp train: error: --data ")
    proc = dkmp("train", "--data", "x", "--out", "y", "--seed", "-3")
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 2 and "argument --seed" in err and err.count("\n") == 1
