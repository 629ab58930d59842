"""``dkmp import-bag`` end to end: the file it writes, and the outputs it refuses."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("rosbags")

from bagcase import import_fails, run_command  # noqa: E402

from dkmp.data import read_dataset  # noqa: E402
from dkmp.errors import InputError, OutputExistsError  # noqa: E402


def test_writes_a_readable_dataset_with_provenance(setup_factory, demos, capsys):
    s = setup_factory(storage="mcap")
    assert run_command(str(s.bag), "--topics", str(s.topics), "--out", str(s.out())) == 0
    assert f"imported 2 demonstrations from {s.bag} (mcap) to {s.out()}" in capsys.readouterr().out
    ds = read_dataset(s.out())
    assert ds.splits is None and ds.metadata["bag"]["name"] == "bag_mcap"
    for got, want in zip(ds.demos, demos):
        np.testing.assert_allclose(got.positions, want.positions, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(got.image, want.image)
        assert got.extra["bag"] == "bag_mcap"


def test_existing_output_needs_force(setup_factory):
    s = setup_factory()
    s.out().write_text("old")
    argv = [str(s.bag), "--topics", str(s.topics), "--out", str(s.out())]
    with pytest.raises(OutputExistsError, match=r"data.h5 already exists; pass force=True"):
        run_command(*argv)
    assert s.out().read_text() == "old"
    assert run_command(*argv, "--force") == 0
    assert len(read_dataset(s.out())) == 2


@pytest.mark.parametrize("which", ["topics", "labels", "bag file"])
def test_output_equal_to_an_input_is_refused(setup_factory, which):
    s = setup_factory()
    target = {
        "topics": s.topics,
        "labels": s.labels,
        "bag file": s.bag / "bag_sqlite3.db3",
    }[which]
    before = target.read_bytes()
    argv = [str(s.bag), "--topics", str(s.topics), "--out", str(target), "--force"]
    with pytest.raises(InputError, match=r"--out .*: that is the input .*; write elsewhere"):
        run_command(*argv)
    assert target.read_bytes() == before


def test_a_split_that_cannot_be_made_leaves_no_file(setup_factory):
    s = setup_factory()
    import_fails(s, InputError, r"need at least 9 demonstrations to split", "--split-seed", "0")


def test_warnings_are_one_line_each_on_stderr(setup_factory, demos, capsys):
    labels = {"demos": {"0": {"skip": True}}}
    from bagcase import labels_content

    labels["demos"]["1"] = labels_content(demos)["demos"]["1"]
    s = setup_factory(labels=labels)
    assert run_command(str(s.bag), "--topics", str(s.topics), "--out", str(s.out())) == 0
    captured = capsys.readouterr()
    assert captured.err.splitlines() == [
        "dkmp import-bag: warning: bag_sqlite3: skipped demonstration 0 (1.000 s to 4.720 s): "
        "labelled skip = true in labels.json"
    ]
    assert "imported 1 demonstrations, 1 skipped" in captured.out


def test_without_rosbags_the_command_says_what_to_install(setup_factory, monkeypatch):
    import sys

    from dkmp.errors import DkmpError

    s = setup_factory()
    monkeypatch.setitem(sys.modules, "rosbags", None)  # as if it were not installed
    with pytest.raises(DkmpError, match=r"needs the rosbags library: pip install 'dkmp\[bags\]'"):
        run_command(str(s.bag), "--topics", str(s.topics), "--out", str(s.out()))
    assert not s.out().exists()


def test_importing_dkmp_does_not_import_rosbags():
    import subprocess
    import sys

    code = "import sys, dkmp, dkmp.cli.import_bag; print('rosbags' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
