"""The append writer: one atomic commit per demonstration; a kill loses at most the one being
committed; the file stays an ordinary dataset file that reads (and trains) everywhere."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from dkmp.data import read_dataset, write_dataset
from dkmp.data.append import DatasetAppender
from dkmp.data.synthetic import toy_dataset
from dkmp.errors import DatasetError


@pytest.fixture(scope="module")
def demos():
    return toy_dataset("phantom", 24, seed=5).demos


def _same(a, b) -> bool:
    return (
        np.array_equal(a.positions, b.positions)
        and np.array_equal(a.landmarks, b.landmarks)
        and a.next_class == b.next_class
        and np.array_equal(a.image, b.image)
    )


def test_append_creates_and_grows_an_ordinary_dataset(demos, tmp_path):
    path = tmp_path / "rec.h5"
    with DatasetAppender(path, metadata={"source": "test"}) as out:
        assert len(out) == 0 and path.exists()
        for k, d in enumerate(demos[:5]):
            assert out.append(d) == k
            assert len(read_dataset(path)) == k + 1  # readable after every commit
    back = read_dataset(path)
    assert back.metadata == {"source": "test"}
    assert back.splits is None
    assert all(_same(a, b) for a, b in zip(back.demos, demos[:5]))
    # A second session goes on where the first stopped.
    again = DatasetAppender(path)
    assert len(again) == 5
    again.append(demos[5])
    assert len(read_dataset(path)) == 6


def test_a_file_written_whole_can_be_appended_to(demos, tmp_path):
    path = tmp_path / "whole.h5"
    from dkmp.data import DemonstrationSet

    write_dataset(path, DemonstrationSet(list(demos[:3])))
    DatasetAppender(path).append(demos[3])
    assert [d.next_class for d in read_dataset(path).demos] == [d.next_class for d in demos[:4]]


def test_a_stored_split_is_refused_unless_dropped(demos, tmp_path):
    path = tmp_path / "split.h5"
    write_dataset(path, toy_dataset("phantom", 24, seed=5))
    with pytest.raises(DatasetError, match="split"):
        DatasetAppender(path)
    out = DatasetAppender(path, drop_split=True)
    out.append(demos[0])
    back = read_dataset(path)
    assert len(back) == 25 and back.splits is None


def test_invalid_or_outlying_demonstrations_leave_the_file_alone(demos, tmp_path):
    path = tmp_path / "rec.h5"
    out = DatasetAppender(path)
    for d in demos[:12]:
        out.append(d)
    before = path.read_bytes()
    bad = demos[12]
    bad = type(bad)(**{**bad.__dict__, "positions": bad.positions * np.nan})
    with pytest.raises(DatasetError, match="demonstration 12"):
        out.append(bad)
    far = demos[12]
    far = type(far)(
        **{
            **far.__dict__,
            "positions": far.positions
            + np.linspace(0, 1, len(far.positions))[:, None] * [0, 0.5, 0],
        }
    )
    with pytest.raises(DatasetError, match="outlier|displacement"):
        out.append(far)
    assert path.read_bytes() == before
    assert len(out) == 12


def test_a_file_changed_by_another_writer_is_refused(demos, tmp_path):
    path = tmp_path / "rec.h5"
    a = DatasetAppender(path)
    b = DatasetAppender(path)
    a.append(demos[0])
    with pytest.raises(DatasetError, match="changed"):
        b.append(demos[1])
    assert len(read_dataset(path)) == 1


#: The recorder of the kill test: appends toy demonstrations, saying after each commit.
RECORDER = textwrap.dedent(
    """
    import sys, time
    from dkmp.data.append import DatasetAppender
    from dkmp.data.synthetic import toy_dataset

    demos = toy_dataset("phantom", 24, seed=5).demos
    out = DatasetAppender(sys.argv[1])
    start = len(out)
    for k in range(start, 24):
        out.append(demos[k])
        print(k + 1, flush=True)
        time.sleep(float(sys.argv[2]))
    """
)


def _record_and_kill(path, commits: int, pause: float, extra_delay: float) -> int:
    """Start the recorder, SIGKILL it once it reported ``commits`` commits (plus a delay);
    return the last count it reported."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-c", RECORDER, str(path), str(pause)],
        stdout=subprocess.PIPE,
        text=True,
        env=env,
    )
    last = 0
    try:
        while last < commits:
            line = proc.stdout.readline()
            assert line, "the recorder ended early"
            last = int(line)
        time.sleep(extra_delay)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return last


def test_a_killed_recording_loses_at_most_the_current_demonstration(demos, tmp_path):
    path = tmp_path / "rec.h5"
    # Killed between two demonstrations (during the pause after a commit).
    done = _record_and_kill(path, 3, pause=1.0, extra_delay=0.2)
    back = read_dataset(path)
    assert len(back) == done == 3
    assert all(_same(a, b) for a, b in zip(back.demos, demos))
    # Killed at once after a commit, with no pause: possibly while committing the next one.
    done = _record_and_kill(path, done + 2, pause=0.0, extra_delay=0.0)
    back = read_dataset(path)
    assert done <= len(back) <= done + 1
    assert all(_same(a, b) for a, b in zip(back.demos, demos))
    # The next session sweeps what the killed commit left and goes on.
    out = DatasetAppender(path)
    out.append(demos[len(out)])
    assert [p.name for p in tmp_path.iterdir()] == ["rec.h5"]
