"""The topic map and the labels file: validated whole before any bag is read; every error
names the file and the key."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags")

from bagcase import TOPIC_MAP, import_fails, labels_content  # noqa: E402

from dkmp.data.importers.labels import load_labels  # noqa: E402
from dkmp.data.importers.topicmap import load_topic_map  # noqa: E402
from dkmp.errors import InputError  # noqa: E402


def test_the_example_topic_map_is_valid():
    tmap = load_topic_map(Path(__file__).parents[2] / "examples" / "topics.toml")
    assert tmap.base_frame == "panda_link0" and tmap.rate == 25.0
    assert tmap.pose.tf_frame == "grasper_tip" and tmap.demos.button == 5
    assert tmap.topics() == {
        "wrench": "/ft_sensor/wrench",
        "image": "/zed2/zed_node/left/image_rect_color",
        "cloud": "/zed2/zed_node/point_cloud/cloud_registered",
        "trigger": "/joy",
    }


def test_defaults(tmp_path):
    path = tmp_path / "t.toml"
    path.write_text(TOPIC_MAP)
    tmap = load_topic_map(path)
    assert (tmap.stamps, tmap.tf.dynamic, tmap.tf.static, tmap.tf.tolerance) == (
        "header",
        "/tf",
        "/tf_static",
        0.05,
    )
    assert (tmap.checks.jump, tmap.checks.gap_periods, tmap.checks.min_gap) == (0.5, 10.0, 0.2)
    assert tmap.checks.sort is False and tmap.wrench.sign == 1.0
    assert tmap.pose.tip_offset == (0.0, 0.0, 0.0) and tmap.labels == tmp_path / "labels.json"


def edit(old: str, new: str) -> str:
    assert old in TOPIC_MAP
    return TOPIC_MAP.replace(old, new)


BAD_MAPS = [
    ("rat = 30\n" + TOPIC_MAP, r"unknown key 'rat' \(known here: base_frame, scenario"),
    (edit('topic = "/tool_pose"', 'topik = "/tool_pose"'), r"unknown key 'pose.topik'"),
    (TOPIC_MAP + "ratee = 30\n", r"unknown key 'demos.ratee'"),
    (edit('base_frame = "panda_link0"\n', ""), r"key 'base_frame': missing \(required\)"),
    (edit('[wrench]\ntopic = "/ft/wrench"\n', ""), r"key 'wrench': missing \(required table\)"),
    (edit("rate = 25.0", 'rate = "fast"'), r"key 'rate': expected a finite number, got 'fast'"),
    (edit("rate = 25.0", "rate = 0"), r"key 'rate': expected a number > 0"),
    (edit('scenario = "ex-vivo"', 'scenario = "lab"'), r"key 'scenario': expected one of phantom"),
    (edit("rate = 25.0", 'stamps = "sim"'), r"key 'stamps': expected one of header, bag"),
    (
        edit('topic = "/tool_pose"', 'topic = "/tool_pose"\ntf_frame = "grasper_tip"'),
        r"key 'pose.topic': give exactly one of 'topic' .* or 'tf_frame'",
    ),
    (edit('topic = "/ft/wrench"', 'topic = "ft/wrench"'), r"key 'wrench.topic': expected an abs"),
    (edit('topic = "/ft/wrench"', 'topic = "/ft/wrench"\nsign = 2'), r"key 'wrench.sign': exp"),
    (
        edit('trigger = "/pedal"', 'trigger = "/pedal"\nranges = [[1.0, 2.0]]'),
        r"key 'demos.trigger': give exactly one of 'trigger' .* or 'ranges'",
    ),
    (edit('trigger = "/pedal"', ""), r"key 'demos.trigger': give exactly one"),
    (
        edit('trigger = "/pedal"', "ranges = [[3.0, 1.0]]"),
        r"key 'demos.ranges': entry 0: stop 1.0 s is not after start 3.0 s",
    ),
    (edit('trigger = "/pedal"', "ranges = [[1.0, 2.0], [1.5, 3.0]]"), r"entry 1: starts at 1.5"),
    (edit('trigger = "/pedal"', 'ranges = [["a", 2]]'), r"key 'demos.ranges': expected a finite"),
    (TOPIC_MAP + '[tf]\ndynamic = "/tf"\nstatic = "/tf"\n', r"'tf.dynamic' and 'tf.static'"),
    (TOPIC_MAP + '[checks]\nsort = "yes"\n', r"key 'checks.sort': expected true or false"),
    (TOPIC_MAP + "[checks]\njump = -1\n", r"key 'checks.jump': expected a number > 0"),
    (
        "image = 3\n" + edit('[image]\ntopic = "/zed2/image"', ""),
        r"key 'image': expected a table, got a number \(3\)",
    ),
    (edit('[cloud]\ntopic = "/zed2/cloud"', "[cloud]"), r"key 'cloud.topic': missing"),
    (TOPIC_MAP + "[pose.extra]\n", r"unknown key 'pose.extra'"),
    (
        TOPIC_MAP.replace('topic = "/tool_pose"', 'tf_frame = "grasper_tip"\nchild_frame = "ee"'),
        r"key 'pose.child_frame': only a pose 'topic' has a child_frame",
    ),
    (
        edit('topic = "/tool_pose"', 'topic = "/tool_pose"\nchild_frame = 3'),
        r"key 'pose.child_frame': expected",
    ),
    (TOPIC_MAP + "[snapshot]\nbefore = -1\n", r"key 'snapshot.before': expected a number >= 0"),
    (TOPIC_MAP + "[snapshot]\nafter = 1\nlate = 2\n", r"unknown key 'snapshot.late'"),
    (TOPIC_MAP.replace("[pose]", "[pose"), r"not valid TOML"),
]


@pytest.mark.parametrize("content, match", BAD_MAPS)
def test_malformed_topic_map(tmp_path, content, match):
    path = tmp_path / "topics.toml"
    path.write_text(content)
    with pytest.raises(InputError, match=match) as info:
        load_topic_map(path)
    assert str(info.value).startswith(f"{path}: ") and "\n" not in str(info.value)


def test_missing_topic_map(tmp_path):
    with pytest.raises(InputError, match=r"nope.toml: no such topic map file"):
        load_topic_map(tmp_path / "nope.toml")


def test_malformed_map_fails_before_the_bag_is_read(setup_factory):
    s = setup_factory(topic_map="ratee = 30\n" + TOPIC_MAP)
    s.bag.rename(s.bag.with_name("gone"))  # the bag is not even looked at
    import_fails(s, InputError, r"topics.toml: unknown key 'ratee'")


def write_labels(tmp_path, content, suffix=".json"):
    path = tmp_path / f"labels{suffix}"
    path.write_text(json.dumps(content) if suffix == ".json" else content)
    return path


@pytest.fixture
def good_labels(demos):
    return labels_content(demos)


def test_labels_in_toml(tmp_path, demos):
    lm = demos[0].landmarks
    rows = "\n".join(
        f"{n} = {lm[k].tolist()}" for k, n in enumerate(("start", "left", "right", "next", "grasp"))
    )
    text = f'specimen = "liver-2"\n[demos.0]\nnext_class = "left"\n{rows}\n[demos.3]\nskip = true\n'
    labels = load_labels(write_labels(tmp_path, text, ".toml"))
    assert labels.specimen == "liver-2" and sorted(labels.demos) == [0, 3]
    np.testing.assert_array_equal(labels.demos[0].landmarks, lm)
    assert labels.demos[3].skip and labels.demos[3].landmarks is None


def bad_label(good, change):
    content = json.loads(json.dumps(good))
    change(content)
    return content


BAD_LABELS = [
    (lambda c: c["demos"]["0"].update(nxt=1), r"unknown key 'demos.0.nxt'"),
    (lambda c: c["demos"]["0"].pop("grasp"), r"key 'demos.0.grasp': missing \(required\)"),
    (lambda c: c["demos"]["0"].update(next_class="up"), r"key 'demos.0.next_class': expected"),
    (lambda c: c["demos"]["0"].update(left=[0, 1]), r"key 'demos.0.left': expected three numbers"),
    (
        lambda c: c["demos"]["0"].update(right=c["demos"]["0"]["left"]),
        r"key 'demos.0': landmarks: landmarks 'left' and 'right' are 0.00 mm apart",
    ),
    (lambda c: c["demos"].update(first={}), r"key 'demos.first': expected a demonstration index"),
    (lambda c: c.update(demos={}), r"key 'demos': holds no demonstration"),
    (lambda c: c.update(frame=""), r"key 'frame': expected a non-empty text"),
]


@pytest.mark.parametrize("change, match", BAD_LABELS)
def test_malformed_labels(tmp_path, good_labels, change, match):
    path = write_labels(tmp_path, bad_label(good_labels, change))
    with pytest.raises(InputError, match=match) as info:
        load_labels(path)
    assert str(info.value).startswith(f"{path}: ") and "\n" not in str(info.value)


def test_labels_file_kinds(tmp_path):
    with pytest.raises(InputError, match=r"labels.yaml: labels file must end in .toml or .json"):
        load_labels(tmp_path / "labels.yaml")
    with pytest.raises(InputError, match=r"labels.json: no such labels file"):
        load_labels(tmp_path / "labels.json")
    with pytest.raises(InputError, match=r"labels.json: not valid JSON"):
        load_labels(write_labels(tmp_path, "{", ".toml").rename(tmp_path / "labels.json"))
    with pytest.raises(InputError, match=r"labels.json: the top level: expected a table"):
        load_labels(write_labels(tmp_path, [1, 2]))


def test_no_specimen_anywhere(setup_factory):
    s = setup_factory(topic_map=TOPIC_MAP.replace('specimen = "liver-1"\n', ""))
    import_fails(s, InputError, r"labels.json: key 'demos.0.specimen': missing, and neither")


def test_no_labels_file_named(setup_factory):
    s = setup_factory(topic_map=TOPIC_MAP.replace('labels = "labels.json"\n', ""))
    import_fails(s, InputError, r"topics.toml: key 'labels': missing, and no --labels file")
    # ... which --labels supplies
    from bagcase import run_command

    assert (
        run_command(
            str(s.bag), "--topics", str(s.topics), "--labels", str(s.labels), "--out", str(s.out())
        )
        == 0
    )
    assert s.out().is_file()


def toml_blocks(markdown: str) -> list[str]:
    parts = markdown.split("```toml\n")[1:]
    return [p.split("```", 1)[0] for p in parts]


def test_the_examples_in_the_docs_are_valid(tmp_path):
    doc = (Path(__file__).parents[2] / "docs" / "import-bag.md").read_text()
    topic_map, labels = toml_blocks(doc)
    (tmp_path / "topics.toml").write_text(topic_map)
    tmap = load_topic_map(tmp_path / "topics.toml")
    assert tmap.pose.tf_frame == "grasper_tip" and tmap.labels == tmp_path / "labels.toml"
    (tmp_path / "labels.toml").write_text(labels)
    lab = load_labels(tmp_path / "labels.toml")
    assert lab.demos[0].next_class == "left" and lab.demos[0].specimen == "liver-2"
    assert lab.demos[1].skip
