"""Round trip: known demonstrations written into a ROS 2 bag by rosbags itself, imported back.

Tolerances (measured, see the asserts): on the recording's own 25 Hz grid, positions come back
to 1e-12 m and forces to 1e-12 N (float64 rounding of the tf chain and of the sensor
rotation); landmarks exactly, or to 1e-12 m through a camera-frame transform; raw and PNG
images exactly; point clouds to float32 precision (1e-6 m through the camera transform,
colours exactly on their 8-bit steps). At another rate the importer interpolates linearly, and
matches numpy's linear interpolation of the original to the same 1e-12.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

pytest.importorskip("rosbags")

import bagkit  # noqa: E402
from bagcase import RATE, TOPIC_MAP, labels_content  # noqa: E402
from float_bounds import U64, assert_within  # noqa: E402

from dkmp import __version__  # noqa: E402
from dkmp.data.importers.rosbag import import_bag  # noqa: E402
from dkmp.errors import DatasetError  # noqa: E402

STORAGES = ("sqlite3", "mcap")
TF_POSE_MAP = TOPIC_MAP.replace('topic = "/tool_pose"', 'tf_frame = "grasper_tip"')


def assert_same(imported, original, *, positions=1e-12, forces=1e-12, image=True) -> None:
    """The bag keeps float64 values and integer nanosecond stamps: on the 25 Hz grid the
    stamps are exact, and the values come back as stored or through a float64 transform of
    coordinates under 2 m (a few roundings, ~1e-15); 1e-12 leaves room.  The cloud is float32
    both ways (xyz within u₃₂ ≈ 6e-8 of 1 m; a colour k/255 rounded once or twice, at most an
    ulp, 6e-8, apart)."""
    assert imported.time.shape == original.time.shape
    np.testing.assert_allclose(imported.time, original.time, rtol=0, atol=1e-12)
    np.testing.assert_allclose(imported.positions, original.positions, rtol=0, atol=positions)
    np.testing.assert_allclose(imported.forces, original.forces, rtol=0, atol=forces)
    np.testing.assert_allclose(imported.landmarks, original.landmarks, rtol=0, atol=1e-12)
    assert imported.next_class == original.next_class
    assert imported.scenario == "ex-vivo"
    assert imported.specimen == "liver-1"
    if image:
        assert imported.image.dtype == np.uint8
        np.testing.assert_array_equal(imported.image, original.image)
    cloud = imported.point_cloud
    assert cloud.dtype == np.float32 and cloud.shape == original.point_cloud.shape
    np.testing.assert_allclose(cloud[:, :3], original.point_cloud[:, :3], rtol=0, atol=1e-6)
    np.testing.assert_allclose(cloud[:, 3:], original.point_cloud[:, 3:], rtol=0, atol=1e-7)


@pytest.mark.parametrize("storage", STORAGES)
@pytest.mark.parametrize("pose_via", ["topic", "tf"])
def test_round_trip_equals_the_original(setup_factory, demos, storage, pose_via):
    topic_map = TOPIC_MAP if pose_via == "topic" else TF_POSE_MAP
    s = setup_factory(storage=storage, pose_via=pose_via, topic_map=topic_map)
    result = import_bag(s.bag, s.topics)
    assert result.skipped == []
    assert len(result.dataset) == len(demos) == 2
    for imported, original in zip(result.dataset.demos, demos):
        assert_same(imported, original)


@pytest.mark.parametrize("storage", STORAGES)
def test_a_pose_topic_stands_for_a_moving_frame_of_the_tf_tree(setup_factory, demos, storage):
    """No /tf for the hand: the tool's PoseStamped topic (of grasper_tip, in the base frame)
    is the tree's moving frame through [pose] child_frame; the wrench, in ft_sensor, hangs off
    the hand in /tf_static (panda_hand → ft_sensor, panda_hand → grasper_tip), which the
    importer turns round under grasper_tip."""
    topic_map = TOPIC_MAP.replace(
        'topic = "/tool_pose"\n', 'topic = "/tool_pose"\nchild_frame = "grasper_tip"\n'
    )
    s = setup_factory(storage=storage, hand_tf=False, topic_map=topic_map)
    result = import_bag(s.bag, s.topics)
    assert result.skipped == [] and len(result.dataset) == 2
    for imported, original in zip(result.dataset.demos, demos):
        assert_same(imported, original)
    # Without child_frame the trees stay apart, and the error says what to do.
    s = setup_factory(storage=storage, hand_tf=False)
    with pytest.raises(DatasetError, match=r"separate tf trees .*name it with \[pose\] child_fr"):
        import_bag(s.bag, s.topics)


@pytest.mark.parametrize("storage", STORAGES)
def test_a_snapshot_just_after_the_press_belongs_to_its_own_demonstration(
    setup_factory, demos, storage
):
    """The camera snapshot 0.3 s after each pedal press: each demonstration gets its own image
    and cloud (not the previous one's), and the provenance says which and how far off."""
    s = setup_factory(storage=storage, snapshot_at=3 * bagkit.NS // 10)
    result = import_bag(s.bag, s.topics)
    assert result.skipped == [] and len(result.dataset) == 2
    for imported, original in zip(result.dataset.demos, demos):
        assert_same(imported, original)
    picks = result.dataset.metadata["demos"]
    assert [d["image_offset_s"] for d in picks] == [0.3, 0.3]
    assert [d["cloud_offset_s"] for d in picks] == [0.3, 0.3]
    assert [d["image_stamp_ns"] for d in picks] == [w[0] + 3 * bagkit.NS // 10
                                                    for w in s.recorded.windows]  # fmt: skip
    assert result.dataset.metadata["snapshot"] == {"before_s": 2.0, "after_s": 0.5}


def test_of_a_frame_before_and_one_after_the_press_the_one_before_is_taken(setup_factory, demos):
    """A camera that streams: a frame 0.1 s before each press (the scene before the pull) and
    one 0.3 s after it (the arm already moving): the one before belongs to the demonstration."""

    def add_late_frames(messages):
        late = []
        for m in messages:
            if m.topic in ("/zed2/image", "/zed2/cloud"):
                stamp = m.time + 4 * bagkit.NS // 10
                msg = bagkit.restamp(m, stamp).msg
                if m.topic == "/zed2/image":  # another picture: the wrong one if it were taken
                    msg = bagkit.image_msg(stamp, np.zeros((4, 6, 3), np.uint8))
                late.append(dataclasses.replace(m, time=stamp, msg=msg))
        return sorted(messages + late, key=lambda m: m.time)

    s = setup_factory(edit=add_late_frames)
    result = import_bag(s.bag, s.topics)
    assert result.skipped == []
    for imported, original in zip(result.dataset.demos, demos):
        assert_same(imported, original)
    assert [d["image_offset_s"] for d in result.dataset.metadata["demos"]] == [-0.1, -0.1]


@pytest.mark.parametrize("storage", STORAGES)
def test_provenance_in_the_metadata(setup_factory, storage):
    s = setup_factory(storage=storage)
    meta = import_bag(s.bag, s.topics).dataset.metadata
    assert meta["generator"] == "dkmp import-bag"
    assert meta["bag"]["name"] == s.bag.name and meta["bag"]["storage"] == storage
    assert meta["bag"]["start_ns"] == bagkit.T0
    assert meta["topics"] == {
        "/ft/wrench": "geometry_msgs/msg/WrenchStamped",
        "/pedal": "std_msgs/msg/Bool",
        "/tf": "tf2_msgs/msg/TFMessage",
        "/tf_static": "tf2_msgs/msg/TFMessage",
        "/tool_pose": "geometry_msgs/msg/PoseStamped",
        "/zed2/cloud": "sensor_msgs/msg/PointCloud2",
        "/zed2/image": "sensor_msgs/msg/Image",
    }
    assert [(d["start_ns"], d["stop_ns"]) for d in meta["demos"]] == s.recorded.windows
    assert meta["demos"][0]["start_s"] == pytest.approx(1.0)
    assert meta["topic_map"]["content"]["pose"] == {"topic": "/tool_pose"}
    assert meta["labels"]["content"]["demos"]["0"]["next_class"] == "left"
    assert meta["dkmp_version"] == __version__ and meta["rate_hz"] == RATE
    assert meta["imported_at"].endswith("+00:00")


@pytest.mark.parametrize("fmt", ["png", "jpeg"])
def test_compressed_images_are_decoded(setup_factory, demos, fmt):
    s = setup_factory(image=fmt)
    imported = import_bag(s.bag, s.topics).dataset.demos
    for got, want in zip(imported, demos):
        assert got.image.shape == want.image.shape and got.image.dtype == np.uint8
        diff = np.abs(got.image.astype(int) - want.image.astype(int))
        if fmt == "png":
            assert diff.max() == 0  # lossless
        else:
            assert diff.mean() < 6  # JPEG is lossy: only close


@pytest.mark.parametrize("rate", [10.0, 40.0])
def test_other_rates_interpolate_linearly(setup_factory, demos, rate):
    s = setup_factory(topic_map=TOPIC_MAP.replace("rate = 25.0", f"rate = {rate}"))
    for got, want in zip(import_bag(s.bag, s.topics).dataset.demos, demos):
        end = want.time[-1]
        t = np.arange(0, end + 1e-9, 1 / rate)
        # The last sample is the demonstration's end (moved onto it when within 0.1 period),
        # as an integer nanosecond stamp: within 0.5 ns.
        t = np.append(t, end) if end - t[-1] > 0.1 / rate else np.append(t[:-1], end)
        np.testing.assert_allclose(got.time, t, rtol=0, atol=1e-9)
        for name in ("positions", "forces"):
            ref = np.stack([np.interp(t, want.time, getattr(want, name)[:, d]) for d in range(3)])
            np.testing.assert_allclose(getattr(got, name), ref.T, rtol=0, atol=1e-12)


def test_landmarks_given_in_the_camera_frame(setup_factory, demos):
    r = bagkit.quat_matrix(bagkit.CAMERA_POSE[3])
    t = np.array(bagkit.CAMERA_POSE[2])
    labels = labels_content(demos, frame=bagkit.CAMERA, transform=lambda lm: (lm - t) @ r)
    s = setup_factory(labels=labels)
    for got, want in zip(import_bag(s.bag, s.topics).dataset.demos, demos):
        np.testing.assert_allclose(got.landmarks, want.landmarks, rtol=0, atol=1e-12)


def test_joy_button_delimits_demonstrations(setup_factory, demos):
    def pedal_to_joy(messages):
        out = []
        for m in messages:
            if m.topic == "/pedal":
                buttons = [0, int(m.msg.data), 0]
                m = bagkit.Message(
                    "/joy", "sensor_msgs/msg/Joy", m.time, bagkit.joy_msg(m.time, buttons)
                )
            out.append(m)
        return out

    topic_map = TOPIC_MAP.replace('trigger = "/pedal"', 'trigger = "/joy"\nbutton = 1')
    s = setup_factory(edit=pedal_to_joy, topic_map=topic_map)
    for got, want in zip(import_bag(s.bag, s.topics).dataset.demos, demos):
        assert_same(got, want)


def test_time_ranges_delimit_demonstrations(setup_factory, demos):
    # The second demonstration's window, in seconds since the bag's first message.
    s0 = setup_factory()
    a, b = ((t - bagkit.T0) / 1e9 for t in s0.recorded.windows[1])
    topic_map = TOPIC_MAP.replace('trigger = "/pedal"', f"ranges = [[{a}, {b}]]")
    labels = labels_content(demos[1:])
    s = setup_factory(topic_map=topic_map, labels=labels)
    (got,) = import_bag(s.bag, s.topics).dataset.demos
    assert_same(got, demos[1])


def test_optional_image_and_cloud(setup_factory, demos):
    topic_map = TOPIC_MAP.replace('[image]\ntopic = "/zed2/image"\n', "").replace(
        '[cloud]\ntopic = "/zed2/cloud"\n', ""
    )
    s = setup_factory(topic_map=topic_map)
    got = import_bag(s.bag, s.topics).dataset.demos[0]
    assert got.image.shape == (0, 0, 3) and got.point_cloud.shape == (0, 6)
    np.testing.assert_allclose(got.positions, demos[0].positions, rtol=0, atol=1e-12)


def test_pose_in_another_frame_with_a_tip_offset(setup_factory, demos):
    # /tool_pose gives the hand (not the tip) in the camera frame; the map names the tip offset.
    r_cam = bagkit.quat_matrix(bagkit.CAMERA_POSE[3])
    t_cam = np.array(bagkit.CAMERA_POSE[2])
    q_cam = np.array(bagkit.CAMERA_POSE[3])
    tip = np.array(bagkit.TIP_MOUNT[2])

    def conj_mul(a, b):  # quaternion product conj(a) * b, (x, y, z, w)
        ax, ay, az, aw = -a[0], -a[1], -a[2], a[3]
        bx, by, bz, bw = b
        return np.array(
            [
                aw * bx + ax * bw + ay * bz - az * by,
                aw * by - ax * bz + ay * bw + az * bx,
                aw * bz + ax * by - ay * bx + az * bw,
                aw * bw - ax * bx - ay * by - az * bz,
            ]
        )

    def hand_in_camera(messages):
        out = []
        for m in messages:
            if m.topic == "/tool_pose":
                p, o = m.msg.pose.position, m.msg.pose.orientation
                q = np.array([o.x, o.y, o.z, o.w])
                hand = np.array([p.x, p.y, p.z]) - bagkit.quat_matrix(q) @ tip
                stamp = m.msg.header.stamp.sec * bagkit.NS + m.msg.header.stamp.nanosec
                msg = bagkit.pose_msg(
                    stamp, bagkit.CAMERA, r_cam.T @ (hand - t_cam), conj_mul(q_cam, q)
                )
                m = bagkit.Message(m.topic, m.msgtype, m.time, msg)
            out.append(m)
        return out

    topic_map = TOPIC_MAP.replace(
        'topic = "/tool_pose"', 'topic = "/tool_pose"\ntip_offset = [0.0, 0.0, 0.1]'
    )
    s = setup_factory(edit=hand_in_camera, topic_map=topic_map)
    for got, want in zip(import_bag(s.bag, s.topics).dataset.demos, demos):
        assert_same(got, want)


def test_sensor_reporting_the_opposite_force(setup_factory, demos):
    def negate(messages):
        out = []
        for m in messages:
            if m.topic == "/ft/wrench":
                f = m.msg.wrench.force
                stamp = m.msg.header.stamp.sec * bagkit.NS + m.msg.header.stamp.nanosec
                msg = bagkit.wrench_msg(stamp, "ft_sensor", (-f.x, -f.y, -f.z))
                m = bagkit.Message(m.topic, m.msgtype, m.time, msg)
            out.append(m)
        return out

    topic_map = TOPIC_MAP.replace('topic = "/ft/wrench"', 'topic = "/ft/wrench"\nsign = -1')
    s = setup_factory(edit=negate, topic_map=topic_map)
    for got, want in zip(import_bag(s.bag, s.topics).dataset.demos, demos):
        np.testing.assert_allclose(got.forces, want.forces, rtol=0, atol=1e-12)


def test_bag_time_instead_of_header_stamps(setup_factory, demos):
    # Header stamps on another clock (a simulator's, from 0): the bag's receive times are used.
    def sim_clock(messages):
        out = []
        for m in messages:
            if m.msgtype != "std_msgs/msg/Bool":
                m = bagkit.restamp(m, m.time - bagkit.T0 + 12345)
            out.append(m)
        return out

    topic_map = TOPIC_MAP.replace("rate = 25.0", 'rate = 25.0\nstamps = "bag"')
    s = setup_factory(edit=sim_clock, topic_map=topic_map)
    for got, want in zip(import_bag(s.bag, s.topics).dataset.demos, demos):
        assert_same(got, want)


def test_off_grid_recording_keeps_its_endpoint(setup_factory):
    # The toy demonstrations at their own times (about 30 Hz, not on the 25 Hz grid).
    from dkmp.data.synthetic import toy_dataset

    originals = toy_dataset("ex-vivo", 12, seed=0).demos[:2]
    for d in originals:
        d.point_cloud[:, 3:] = np.round(d.point_cloud[:, 3:] * 255) / 255
    s = setup_factory(demos=originals)
    for got, want in zip(import_bag(s.bag, s.topics).dataset.demos, originals):
        # Stamps are integer nanoseconds: each time within 0.5 ns of its own.
        assert np.diff(got.time)[:-1] == pytest.approx(1 / RATE, abs=1e-9)
        assert got.time[-1] == pytest.approx(want.time[-1], abs=1e-9)
        np.testing.assert_allclose(got.positions[-1], want.positions[-1], rtol=0, atol=1e-12)
        # Linear interpolation of the original, up to the stamps' rounding: the nodes and
        # the query each within 0.5 ns, so the interpolant within 1 ns times the steepest
        # slope (plus a few roundings of the values).
        for name in ("positions", "forces"):
            values = getattr(want, name)
            slope = np.abs(np.diff(values, axis=0) / np.diff(want.time)[:, None]).max(axis=0)
            atol = 1e-9 * slope + 8 * U64 * np.abs(values).max(axis=0)
            ref = np.stack([np.interp(got.time, want.time, values[:, k]) for k in range(3)], 1)
            assert_within(getattr(got, name), ref, atol, name)


@pytest.mark.parametrize("storage, suffix", [("sqlite3", ".db3"), ("mcap", ".mcap")])
def test_the_storage_file_alone_is_a_bag(setup_factory, demos, storage, suffix):
    s = setup_factory(storage=storage)
    result = import_bag(s.bag / f"{s.bag.name}{suffix}", s.topics)
    assert result.dataset.metadata["bag"]["storage"] == storage
    for got, want in zip(result.dataset.demos, demos):
        assert_same(got, want)
