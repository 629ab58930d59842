"""Bad bags: each gives one clear error line naming the topic/field/file (and no output file),
or a logged skip where skipping is the right call."""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
import pytest

pytest.importorskip("rosbags")

import bagkit  # noqa: E402
from bagcase import TOPIC_MAP, import_fails, labels_content  # noqa: E402

from dkmp.data.importers.rosbag import import_bag  # noqa: E402
from dkmp.errors import DatasetError, InputError  # noqa: E402


def drop(topic: str, keep=lambda i, m: False):
    """An edit removing the messages of ``topic`` (except those ``keep(i, message)`` wants)."""

    def edit(messages):
        out, i = [], 0
        for m in messages:
            if m.topic == topic:
                i += 1
                if not keep(i - 1, m):
                    continue
            out.append(m)
        return out

    return edit


def restamp(topic: str, change):
    """An edit giving message i of ``topic`` the header stamp ``change(i, stamp)``."""

    def edit(messages):
        out, i = [], 0
        for m in messages:
            if m.topic == topic:
                stamp = m.msg.header.stamp.sec * bagkit.NS + m.msg.header.stamp.nanosec
                m = bagkit.restamp(m, change(i, stamp))
                i += 1
            out.append(m)
        return out

    return edit


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_missing_topic(setup_factory, storage):
    s = setup_factory(storage=storage, edit=drop("/ft/wrench"))
    msg = import_fails(s, DatasetError, r"topic /ft/wrench \(wrench.topic in topics.toml\) is not")
    assert "/tool_pose" in msg  # the bag's topics are listed


def test_unknown_message_type(setup_factory):
    def as_point(messages):
        out = []
        for m in messages:
            if m.topic == "/tool_pose":
                point = bagkit.T["geometry_msgs/msg/PointStamped"](
                    header=m.msg.header, point=m.msg.pose.position
                )
                m = bagkit.Message(m.topic, "geometry_msgs/msg/PointStamped", m.time, point)
            out.append(m)
        return out

    s = setup_factory(edit=as_point)
    import_fails(
        s,
        DatasetError,
        r"topic /tool_pose \(pose.topic\) has message type geometry_msgs/msg/PointStamped; "
        r"expected geometry_msgs/msg/PoseStamped",
    )


def test_clock_jump_backwards(setup_factory):
    # From message 30 on, the pose clock restarts 3 s earlier.
    s = setup_factory(edit=restamp("/tool_pose", lambda i, t: t - 3 * bagkit.NS * (i >= 30)))
    import_fails(
        s, DatasetError, r"/tool_pose: clock jump: the stamp of message 30 \(-?\d+\.\d+ s\)"
    )


def test_clock_jump_forwards_inside_a_demonstration(setup_factory):
    # The pose publisher stops for 1.2 s in the middle of the first demonstration.
    s = setup_factory(edit=drop("/tool_pose", keep=lambda i, m: not 30 <= i < 60))
    import_fails(
        s,
        DatasetError,
        r"/tool_pose: clock jump forwards in demonstration 0 \(1\.000 s to 4\.720 s\): "
        r"no message between 2\.160 s and 3\.400 s",
    )


def test_gap_between_demonstrations_is_no_error(setup_factory, demos):
    # The pose topic is silent between the demonstrations: harmless.
    s = setup_factory(idle=5 * bagkit.NS)
    assert len(import_bag(s.bag, s.topics).dataset) == 2


def swap_stamps(k: int):
    return restamp("/tool_pose", lambda i, t: t + 40_000_000 * ((i == k) - (i == k + 1)))


def test_unsorted_stamps(setup_factory):
    s = setup_factory(edit=swap_stamps(10))
    import_fails(
        s,
        DatasetError,
        r"/tool_pose: unsorted stamps: message 11 \(1\.400 s\) is stamped before an earlier "
        r"message .*set checks\.sort = true",
    )


def test_unsorted_stamps_sorted_when_asked(setup_factory, demos, caplog):
    s = setup_factory(edit=swap_stamps(10), topic_map=TOPIC_MAP + "\n[checks]\nsort = true\n")
    with caplog.at_level(logging.WARNING, logger="dkmp.data.importers"):
        got = import_bag(s.bag, s.topics).dataset.demos
    assert "/tool_pose: 1 message(s) out of order" in caplog.text
    # Messages 10 and 11 swapped stamps (and so positions): sorted, one stamp repeats and goes.
    assert got[0].time.shape == demos[0].time.shape
    assert np.abs(got[0].positions - demos[0].positions).max() < 2e-3


def test_empty_demonstration_is_skipped_and_logged(setup_factory, demos, caplog):
    # A 10 ms tap on the pedal while nothing moves: an empty demonstration between the two.
    def tap(messages):
        t = bagkit.T0 + 5 * bagkit.NS + 500_000_000
        return sorted(
            messages
            + [
                bagkit.Message("/pedal", "std_msgs/msg/Bool", t, bagkit.bool_msg(True)),
                bagkit.Message("/pedal", "std_msgs/msg/Bool", t + 10**7, bagkit.bool_msg(False)),
            ],
            key=lambda m: m.time,
        )

    labels = labels_content(demos)
    labels["demos"] = {"0": labels["demos"]["0"], "2": labels["demos"]["1"]}
    s = setup_factory(edit=tap, labels=labels)
    with caplog.at_level(logging.WARNING, logger="dkmp.data.importers"):
        result = import_bag(s.bag, s.topics)
    assert [d.extra["bag_index"] for d in result.dataset.demos] == [0, 2]
    (skip,) = result.skipped
    assert skip.index == 1
    assert "demonstration 1 (5.500 s to 5.510 s): empty (no /tool_pose messages" in skip.reason
    assert "skipped demonstration 1" in caplog.text
    assert result.dataset.metadata["skipped"] == [{"bag_index": 1, "reason": skip.reason}]
    np.testing.assert_allclose(result.dataset.demos[1].positions, demos[1].positions, atol=1e-12)


def test_only_empty_demonstrations_is_an_error(setup_factory):
    topic_map = TOPIC_MAP.replace('trigger = "/pedal"', "ranges = [[0.1, 0.5], [5.0, 5.3]]")
    s = setup_factory(topic_map=topic_map)
    import_fails(s, DatasetError, r"no demonstration to import \(2 found, all skipped; first: ")


def test_demonstration_labelled_skip(setup_factory, demos):
    labels = labels_content(demos)
    labels["demos"]["0"] = {"skip": True}
    s = setup_factory(labels=labels)
    result = import_bag(s.bag, s.topics)
    assert len(result.dataset) == 1 and result.skipped[0].index == 0
    assert "labelled skip = true" in result.skipped[0].reason


def test_missing_transform(setup_factory):
    no_sensor_mount = drop("/tf_static", keep=lambda i, m: i == 0)
    s = setup_factory(edit=no_sensor_mount)
    import_fails(
        s,
        DatasetError,
        r"no transform from 'ft_sensor' to 'panda_link0': frame 'ft_sensor' is in neither",
    )


def test_transform_not_known_at_the_time(setup_factory):
    # /tf stops 0.4 s before the end of the second demonstration: no extrapolation.
    s0 = setup_factory()
    end = s0.recorded.windows[1][1] - 400_000_000
    s = setup_factory(edit=drop("/tf", keep=lambda i, m: m.time <= end))
    import_fails(
        s,
        DatasetError,
        r"/tf: transform 'panda_link0' → 'panda_hand': needed at 9\.\d+ s, but it is known only "
        r"from 1\.000 s to 9\.080 s",
    )


def test_no_image_near_a_demonstration_is_a_logged_skip(setup_factory, demos):
    first_image_only_late = drop("/zed2/image", keep=lambda i, m: i == 1)
    s = setup_factory(edit=first_image_only_late)
    result = import_bag(s.bag, s.topics)
    assert [d.extra["bag_index"] for d in result.dataset.demos] == [1]
    assert (
        "demonstration 0: no /zed2/image message from 2 s before to 0.5 s after its start "
        "1.000 s ([snapshot] before/after)"
    ) in result.skipped[0].reason


def test_an_image_from_before_the_previous_demonstrations_end_is_never_taken(setup_factory, demos):
    """The second demonstration's own snapshot is lost: the first one's (taken before the
    first retraction, within the window's 2 s only if the window ignored the first's end) must
    not stand in for it."""
    second_image_lost = drop("/zed2/image", keep=lambda i, m: i == 0)
    s = setup_factory(
        edit=second_image_lost,
        topic_map=TOPIC_MAP + "\n[snapshot]\nbefore = 60.0\nafter = 0.5\n",
    )
    result = import_bag(s.bag, s.topics)
    assert [d.extra["bag_index"] for d in result.dataset.demos] == [0]
    reason = result.skipped[0].reason
    assert "demonstration 1: no /zed2/image message from 60 s before to 0.5 s after" in reason
    assert "after the previous one's end 4.720 s" in reason


def test_labels_must_cover_every_demonstration(setup_factory, demos):
    labels = labels_content(demos)
    del labels["demos"]["1"]
    s = setup_factory(labels=labels)
    import_fails(
        s, InputError, r"labels.json: no entry for demonstration 1 \(6\.720 s to 9\.480 s\)"
    )


def test_labels_for_demonstrations_that_are_not_there(setup_factory, demos):
    labels = labels_content(demos)
    labels["demos"]["5"] = labels["demos"]["1"]
    s = setup_factory(labels=labels)
    import_fails(s, InputError, r"labels.json: labels for demonstrations 5, but \[demos\] of")


def test_pedal_never_pressed(setup_factory):
    s = setup_factory(edit=drop("/pedal", keep=lambda i, m: not m.msg.data))
    import_fails(s, DatasetError, r"trigger /pedal is never pressed \(3 messages\)")


def test_not_a_bag(setup_factory, tmp_path):
    s = setup_factory()
    empty = tmp_path / "not_a_bag"
    empty.mkdir()
    s = dataclasses.replace(s, bag=empty)
    import_fails(s, DatasetError, r"not_a_bag: not a readable ROS 2 bag")


def test_header_stamps_never_set(setup_factory):
    s = setup_factory(edit=restamp("/ft/wrench", lambda i, t: 0))
    import_fails(
        s, DatasetError, r'/ft/wrench: message 0 has a zero header stamp .* stamps = "bag"'
    )


def test_trigger_button_must_match_the_trigger_type(setup_factory):
    with_button = TOPIC_MAP.replace('trigger = "/pedal"', 'trigger = "/pedal"\nbutton = 0')
    s = setup_factory(topic_map=with_button)
    import_fails(
        s,
        InputError,
        r"topics.toml: key 'demos.button': only a sensor_msgs/msg/Joy has buttons; /pedal is a "
        r"std_msgs/msg/Bool topic",
    )


def test_joy_button_out_of_range(setup_factory):
    def pedal_to_joy(messages):
        return [
            bagkit.Message("/pedal", "sensor_msgs/msg/Joy", m.time, bagkit.joy_msg(m.time, [1]))
            if m.topic == "/pedal"
            else m
            for m in messages
        ]

    s = setup_factory(
        edit=pedal_to_joy,
        topic_map=TOPIC_MAP.replace('trigger = "/pedal"', 'trigger = "/pedal"\nbutton = 4'),
    )
    import_fails(s, DatasetError, r"/pedal: demos.button = 4, but the Joy messages have 1 button")
    s = setup_factory(edit=pedal_to_joy)
    import_fails(s, InputError, r"key 'demos.button': missing; /pedal is a sensor_msgs/msg/Joy")
