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

from dkmp.cli.main import main
from dkmp.data import write_dataset
from dkmp.data.synthetic import toy_dataset
from dkmp.model.endpoint import TrainingConfig
from dkmp.model.policy import DKMPConfig, DKMPPolicy

SRC = str(Path(__file__).resolve().parents[1] / "src")
LANDMARKS = {
    "start": [0, 0, 0],
    "left": [-0.02, 0.05, 0.01],
    "right": [0.02, 0.05, 0.01],
    "next": [-0.01, 0.05, 0.01],
    "grasp": [0, 0.02, 0.015],
}
SLOW = ["--epochs", "1000000", "--quiet", "--threads", "1"]
#: What the ``dkmp`` console script runs (``[project.scripts]``), from the source tree.
CONSOLE_SCRIPT = "import sys; from dkmp.cli import main; sys.exit(main())"


def dkmp(*argv: str, python: tuple[str, ...] = (), **kwargs) -> subprocess.Popen:
    """``dkmp ARGV`` as the shell runs it (``python``: options of the interpreter)."""
    env = {**os.environ, "PYTHONPATH": SRC, "OMP_NUM_THREADS": "1"}
    options = {"stdout": subprocess.PIPE, "stderr": subprocess.PIPE, "text": True, **kwargs}
    return subprocess.Popen(
        [sys.executable, *python, "-c", CONSOLE_SCRIPT, *argv], env=env, **options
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
    tmp = wait_for_temporary(tmp_path, proc)
    # Into the training: the phantom dataset is written into the temporary before it starts.
    wait_for(lambda: (tmp / "phantom.h5").exists(), proc)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130  # exactly: not the interpreter ending itself by SIGINT
    assert err == "dkmp demo: interrupted\n"
    assert sorted(tmp_path.iterdir()) == []


def wait_for(condition, proc: subprocess.Popen, timeout: float = 60) -> None:
    end = time.monotonic() + timeout
    while not condition():
        assert proc.poll() is None, proc.communicate()
        if time.monotonic() > end:
            proc.kill()
            raise AssertionError(f"the run did not get there in {timeout} s")
        time.sleep(0.01)


def test_ctrl_c_during_the_imports_exits_130_with_one_line(tmp_path):
    # -X importtime: a line on stderr as each module's import ends.  dkmp.errors is the first
    # module of the `dkmp` package, imported after dkmp.cli put its handler in place; the
    # signal then lands in the imports that follow (numpy, and all of dkmp.cli.main's), where
    # Python's own handler gave a traceback and the interpreter's end by SIGINT.
    out = tmp_path / "out"
    importtime = ("-X", "importtime")
    # Unbuffered: reading up to that line takes nothing beyond it from the pipe.
    options = {"stdout": subprocess.DEVNULL, "text": False, "bufsize": 0}
    proc = dkmp("demo", "--out", str(out), "--demos", "12", *SLOW, python=importtime, **options)
    for line in iter(proc.stderr.readline, b""):
        if line.rsplit(b"|", 1)[-1].strip() == b"dkmp.errors":
            break
    else:
        raise AssertionError(f"dkmp.errors was never imported (status {proc.wait()})")
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    lines = [line for line in err.decode().splitlines() if not line.startswith("import time:")]
    assert (proc.returncode, lines) == (130, ["dkmp demo: interrupted"])
    assert sorted(tmp_path.iterdir()) == []


def test_main_called_from_python_returns_130_and_leaves_sigint_alone(monkeypatch, capsys, tmp_path):
    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr("dkmp.cli.demo.cmd_demo", interrupted)
    handler = signal.getsignal(signal.SIGINT)
    assert main(["demo", "--out", str(tmp_path / "out")]) == 130
    assert capsys.readouterr().err == "dkmp demo: interrupted\n"
    assert signal.getsignal(signal.SIGINT) is handler and sorted(tmp_path.iterdir()) == []


SWALLOWER = """\
import os
import signal


def swallow():
    try:
        os.kill(os.getpid(), signal.SIGINT)
        for _ in range(100_000):
            pass
    except:  # noqa: E722  as Cython's, around the registration of its memoryviews
        pass
"""
SWALLOWED = """\
import sys
import time

from dkmp import _interrupt

_interrupt.install()
try:
    {run}
    print("survived")
    end = time.monotonic() + 10
    while time.monotonic() < end:
        time.sleep(0.001)
    print("not interrupted")
except KeyboardInterrupt:
    sys.exit(_interrupt.interrupted("test"))
"""


@pytest.mark.parametrize(
    "run",
    [
        # Python's handler: the import swallows the interrupt, which is lost.  dkmp's: kept
        # until the import is done, then raised on the line that follows it.
        "import swallows_on_import",
        # At run time, the interrupt is raised again where the swallowing code gave it up.
        "import swallower; swallower.swallow()",
    ],
)
def test_an_interrupt_swallowed_by_a_bare_except_is_raised_again(run, tmp_path):
    (tmp_path / "swallower.py").write_text(SWALLOWER)
    (tmp_path / "swallows_on_import.py").write_text("import swallower\n\nswallower.swallow()\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([SRC, str(tmp_path)])}
    proc = subprocess.run(
        [sys.executable, "-c", SWALLOWED.format(run=run)],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert (proc.returncode, proc.stdout, proc.stderr) == (130, "", "dkmp test: interrupted\n")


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
