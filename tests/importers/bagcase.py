"""Test helper: a bag, its topic map and its labels in one folder, and running the command.

Used by the importer's tests (with :mod:`bagkit`, which records the bags); the fixtures that
build these live in ``conftest.py``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import bagkit
import numpy as np
import pytest

from dkmp.cli.import_bag import register
from dkmp.landmarks import LANDMARK_NAMES

RATE = 25.0  # Hz: the rate of dkmp's simulated data, and the import rate of the tests

TOPIC_MAP = """\
base_frame = "panda_link0"
scenario = "ex-vivo"
specimen = "liver-1"
rate = 25.0
labels = "labels.json"

[pose]
topic = "/tool_pose"

[wrench]
topic = "/ft/wrench"

[image]
topic = "/zed2/image"

[cloud]
topic = "/zed2/cloud"

[demos]
trigger = "/pedal"
"""


def on_grid(demo, rate: float = RATE):
    """``demo`` resampled at ``rate`` from t = 0, colours on 8-bit steps (as a PointCloud2
    carries them), so that a bag round trip can reproduce it exactly."""
    t = np.arange(0.0, demo.time[-1], 1.0 / rate)
    lin = lambda v: np.stack([np.interp(t, demo.time, v[:, d]) for d in range(3)], 1)  # noqa: E731
    cloud = demo.point_cloud.copy()
    cloud[:, 3:] = (np.round(cloud[:, 3:] * 255) / 255).astype(np.float32)
    return dataclasses.replace(
        demo, time=t, positions=lin(demo.positions), forces=lin(demo.forces), point_cloud=cloud
    )


def labels_content(demos, frame: str | None = None, transform=None) -> dict:
    """The labels file of ``demos`` (JSON form); ``transform`` maps base-frame landmarks into
    ``frame``."""
    out: dict = {"demos": {}}
    if frame is not None:
        out["frame"] = frame
    for i, d in enumerate(demos):
        lm = d.landmarks if transform is None else transform(d.landmarks)
        entry = {"next_class": d.next_class}
        entry.update({name: lm[k].tolist() for k, name in enumerate(LANDMARK_NAMES)})
        out["demos"][str(i)] = entry
    return out


@dataclasses.dataclass
class Setup:
    """A folder with a bag, its topic map and its labels."""

    root: Path
    bag: Path
    topics: Path
    labels: Path
    recorded: bagkit.Recorded

    def out(self, name: str = "data.h5") -> Path:
        return self.root / name


def make_setup(
    root: Path,
    demos,
    *,
    storage: str = "sqlite3",
    topic_map: str = TOPIC_MAP,
    labels: dict | None = None,
    edit=None,
    **record_kw,
) -> Setup:
    """Record ``demos``, let ``edit`` change the message list (a bad bag), write it all."""
    root.mkdir(parents=True, exist_ok=True)
    rec = bagkit.record(demos, **record_kw)
    messages = rec.messages if edit is None else edit(list(rec.messages))
    bag = bagkit.write_bag(root / f"bag_{storage}", messages, storage)
    topics = root / "topics.toml"
    topics.write_text(topic_map)
    labels_path = root / "labels.json"
    labels_path.write_text(json.dumps(labels if labels is not None else labels_content(demos)))
    return Setup(root, bag, topics, labels_path, rec)


def run_command(*argv: str) -> int:
    """Run ``dkmp import-bag ARGV`` through its own parser (as ``dkmp.cli.main`` will)."""
    parser = argparse.ArgumentParser(prog="dkmp")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["import-bag", *argv])
    return args.func(args)


def import_fails(s: Setup, error: type, match: str, *extra: str) -> str:
    """Run the command on ``s``; check that it raises ``error`` matching ``match`` with a
    one-line message, and that nothing (not even a temporary file) is left at the output."""
    out = s.out()
    with pytest.raises(error, match=match) as info:
        run_command(str(s.bag), "--topics", str(s.topics), "--out", str(out), *extra)
    message = str(info.value)
    assert "\n" not in message
    assert not out.exists()
    assert not [p.name for p in out.parent.iterdir() if p.name.startswith(f".{out.name}")]

    return message
