"""The importer's parts on their own: tf buffer, stamp checks, clock, message decoding."""

from __future__ import annotations

import logging

import numpy as np
import pytest

pytest.importorskip("rosbags")

import bagkit  # noqa: E402
from float_bounds import U32, U64  # noqa: E402

from dkmp.data.importers import messages  # noqa: E402
from dkmp.data.importers.streams import NS, BagClock, gap_limit, interpolate, order_stamps, ticks  # noqa: E402
from dkmp.data.importers.tf import TransformBuffer, slerp  # noqa: E402
from dkmp.data.importers.topicmap import Checks  # noqa: E402
from dkmp.errors import DatasetError  # noqa: E402
from dkmp.frames import quaternion_matrix  # noqa: E402

CLOCK = BagClock(0)
CHECKS = Checks(jump=0.5, gap_periods=10.0, min_gap=0.2, sort=False)


def yaw_q(angle):
    angle = np.atleast_1d(angle)
    return np.stack([0 * angle, 0 * angle, np.sin(angle / 2), np.cos(angle / 2)], 1)


# -- tf ---------------------------------------------------------------------------------------


def test_slerp_turns_at_constant_rate():
    # First order: the dot product within 4u, its arccos (sin 0.6 ≈ 0.56) within 8u, the
    # weights (sines over a sine) within 4u, the sum and the normalization 2u each, the
    # reference's sine and cosine u: within ~20u ≈ 2e-15 of each other; 4e-15 leaves room.
    q = slerp(yaw_q(0.2), yaw_q(1.4), np.array([0.25]))
    np.testing.assert_allclose(q, yaw_q(0.5), rtol=0, atol=36 * U64)
    # q and -q are one rotation: slerp takes the short way.  The matrix's entries move by at
    # most 4 |δq| (quadratic in q), and their formula adds 4u.
    q = slerp(yaw_q(0.2), -yaw_q(0.6), np.array([0.5]))
    np.testing.assert_allclose(
        quaternion_matrix(q), quaternion_matrix(yaw_q(0.4)), rtol=0, atol=(4 * 36 + 8) * U64
    )


def test_chained_lookup_interpolates_and_meets_at_the_common_ancestor():
    buf = TransformBuffer(CLOCK, tolerance=0.0)
    stamps = np.array([0, NS], dtype=np.int64)
    # base → hand moves 1 m along x in 1 s while turning 90° about z.
    buf.add_dynamic(
        "base", "hand", stamps, [[0, 0, 0], [1, 0, 0]], yaw_q([0, np.pi / 2]), "/tf", NS
    )
    buf.add_static("hand", "tip", [0.1, 0, 0], [0, 0, 0, 1], "/tf_static")
    buf.add_static("base", "camera", [0, 2, 0], yaw_q(np.pi)[0], "/tf_static")
    rot, trans = buf.lookup("base", "tip", np.array([NS // 2]))
    angle = np.pi / 4
    # Interpolated halfway and turned: a few roundings of numbers ≤ 1 (the default rtol=1e-7
    # is far above; z stays exactly 0 through a turn about z).
    np.testing.assert_allclose(trans[0], [0.5 + 0.1 * np.cos(angle), 0.1 * np.sin(angle), 0])
    # tip in camera: through the common ancestor 'base'.  Two float64 compositions of the
    # transforms (3-term products, a subtraction) of coordinates under 2 m: each within ~8u of
    # 2 m of the exact value.
    rot_c, trans_c = buf.lookup("camera", "tip", np.array([NS // 2]))
    expected = quaternion_matrix(yaw_q(np.pi))[0].T @ (trans[0] - [0, 2, 0])
    np.testing.assert_allclose(trans_c[0], expected, rtol=0, atol=2 * 8 * U64 * 2.0)
    assert buf.dynamic_stamps("camera", "tip").tolist() == [0, NS]


def test_a_moving_frame_from_a_pose_topic_turns_its_static_tree_round():
    """flange → ee static (ee the child), and the pose topic gives ee in base: the flange ends
    up under ee with the inverse mount, and a point of the flange maps through both."""
    buf = TransformBuffer(BagClock(0), tolerance=0.05)
    # A mount that turns about x and is offset sideways: an inversion that drops the rotation
    # of the offset (-t, or -R t instead of -Rᵀ t) shows in every coordinate.
    c = np.cos(np.pi / 4)
    mount_q = np.array([np.sin(np.pi / 8), 0.0, 0.0, np.cos(np.pi / 8)])  # 45° about x
    mount_t = np.array([0.02, 0.03, 0.1])
    buf.add_static("flange", "ee", mount_t, mount_q, "/tf_static")
    buf.add_static("flange", "sensor", [0.01, 0.0, 0.02], [0, 0, 0, 1], "/tf_static")
    stamps = np.array([0, NS])
    ee_q = yaw_q(np.full(2, np.pi / 2))
    buf.add_moving_frame("base", "ee", stamps, np.array([[0.5, 0.0, 0.3]] * 2), ee_q, "/pose", NS)

    # Independently, with 4 x 4 matrices: base ← ee ← flange (the mount inverted) ← sensor.
    def homogeneous(rotation, translation):
        m = np.eye(4)
        m[:3, :3], m[:3, 3] = rotation, translation
        return m

    ee = homogeneous(quaternion_matrix(ee_q[:1])[0], [0.5, 0.0, 0.3])
    flange_ee = homogeneous(np.array([[1, 0, 0], [0, c, -c], [0, c, c]]), mount_t)
    sensor_flange = homogeneous(np.eye(3), [0.01, 0.0, 0.02])
    expected = ee @ np.linalg.inv(flange_ee) @ sensor_flange
    rot, trans = buf.lookup("base", "sensor", np.array([NS // 2]))
    # Three float64 compositions of unit rotations and coordinates under 1 m, against another
    # order of the same products: a few rounding units each; 16 u₆₄ leaves room.
    np.testing.assert_allclose(trans[0], expected[:3, 3], rtol=0, atol=16 * U64)
    np.testing.assert_allclose(rot[0], expected[:3, :3], rtol=0, atol=16 * U64)
    with pytest.raises(DatasetError, match=r"frame 'tool' already moves in /tf \(through 'hand'"):
        buf.add_dynamic("base2", "hand", stamps, np.zeros((2, 3)), yaw_q(np.zeros(2)), "/tf", NS)
        buf.add_static("hand", "tool", [0, 0, 0], [0, 0, 0, 1], "/tf_static")
        buf.add_moving_frame("base", "tool", stamps, np.zeros((2, 3)), yaw_q(np.zeros(2)),
                             "/pose", NS)  # fmt: skip
    loop = TransformBuffer(BagClock(0), tolerance=0.05)
    loop.add_static("flange", "ee", [0.0, 0.0, 0.1], mount_q, "/tf_static")
    loop.add_static("flange", "sensor", [0.0, 0.0, 0.02], [0, 0, 0, 1], "/tf_static")
    with pytest.raises(DatasetError, match=r"'sensor' and 'ee' are already in one tf tree"):
        loop.add_moving_frame("sensor", "ee", stamps, np.zeros((2, 3)), yaw_q(np.zeros(2)),
                              "/pose", NS)  # fmt: skip
    loop.lookup("flange", "ee", np.array([0]))  # the tree is untouched by the refusal


def test_tf_errors_name_frames_and_times():
    buf = TransformBuffer(BagClock(0), tolerance=0.05)
    buf.add_dynamic(
        "base",
        "hand",
        np.array([0, 10**8, 2 * 10**8, 3 * NS]),
        np.zeros((4, 3)),
        yaw_q(np.zeros(4)),
        "/tf",
        10**9,
    )
    with pytest.raises(DatasetError, match=r"frame 'cam' is in neither /tf nor /tf_static"):
        buf.lookup("base", "cam", np.array([0]))
    buf.add_static("world", "cam", [0, 0, 0], [0, 0, 0, 1], "/tf_static")
    with pytest.raises(DatasetError, match=r"separate tf trees \(rooted at 'world' and 'base'\)"):
        buf.lookup("base", "cam", np.array([0]))
    with pytest.raises(DatasetError, match=r"needed at 3\.100 s, but it is known only from 0\.000"):
        buf.lookup("base", "hand", np.array([3_100_000_000]))
    buf.lookup("base", "hand", np.array([3_040_000_000]))  # within the tolerance: held
    with pytest.raises(DatasetError, match=r"clock jump forwards: no transform between 0\.200 s "):
        buf.lookup("base", "hand", np.array([NS]))
    with pytest.raises(DatasetError, match=r"frame 'hand' has two parents, 'base' \(/tf\) and"):
        buf.add_static("world", "hand", [0, 0, 0], [0, 0, 0, 1], "/tf_static")
    with pytest.raises(DatasetError, match=r"'base' → 'hand' is both static \(/tf_static\)"):
        buf.add_static("base", "hand", [0, 0, 0], [0, 0, 0, 1], "/tf_static")
    with pytest.raises(DatasetError, match=r"frames base → hand → base form a loop"):
        buf.add_static("hand", "base", [0, 0, 0], [0, 0, 0, 1], "/tf_static")
    with pytest.raises(DatasetError, match=r"message 0 has an invalid quaternion"):
        buf.add_static("hand", "x", [0, 0, 0], [0, 0, 0, 0], "/tf_static")


# -- stamps -----------------------------------------------------------------------------------


def test_order_stamps(caplog):
    with pytest.raises(DatasetError, match=r"/a: message 1 has a zero header stamp"):
        order_stamps(np.array([5, 0]), "/a", CHECKS, CLOCK)
    ok = np.array([0, 10, 20, 30]) * 10**6 + NS
    assert order_stamps(ok, "/a", CHECKS, BagClock(NS)).tolist() == [0, 1, 2, 3]
    repeated = np.array([0, 10, 10, 20]) * 10**6 + NS
    with pytest.raises(
        DatasetError,
        match=r"/a: unsorted stamps: message 2 \(0\.010 s\) is "
        r"stamped at an earlier message",
    ):
        order_stamps(repeated, "/a", CHECKS, BagClock(NS))
    sort = Checks(0.5, 10.0, 0.2, True)
    with caplog.at_level(logging.WARNING):
        assert order_stamps(repeated, "/a", sort, BagClock(NS)).tolist() == [0, 1, 3]
    assert "1 repeated stamps dropped" in caplog.text
    # A slow drift: each stamp is after its neighbour but before an earlier one.
    drift = np.array([0, 100, 50, 60, 200]) * 10**6 + NS
    assert order_stamps(drift, "/a", sort, BagClock(NS)).tolist() == [0, 2, 3, 1, 4]
    jump = np.array([0, 700, 100]) * 10**6 + NS
    with pytest.raises(
        DatasetError,
        match=r"/a: clock jump: the stamp of message 2 \(0\.100 s\) "
        r"is 0\.600 s before",
    ):
        order_stamps(jump, "/a", sort, BagClock(NS))


def test_gap_limit_and_ticks():
    stamps = np.arange(0, 100) * 10**6  # 1 kHz
    assert gap_limit(stamps, CHECKS) == 200_000_000  # the floor: 0.2 s
    assert gap_limit(stamps * 100, CHECKS) == NS  # 10 periods of 0.1 s
    grid = ticks(5 * NS, 5 * NS + 120_000_000, 25.0)
    assert grid.tolist() == [5 * NS + k * 40_000_000 for k in range(4)]
    assert ticks(0, 39_999_999, 25.0).tolist() == [0]  # shorter than a period: empty
    # The end is kept: added after the last whole period, or moved onto when very close.
    assert ticks(0, 100_000_000, 25.0).tolist() == [0, 40_000_000, 80_000_000, 100_000_000]
    assert ticks(0, 82_000_000, 25.0).tolist() == [0, 40_000_000, 82_000_000]
    values = np.array([[0.0, 1.0], [2.0, 3.0]])
    out = interpolate(np.array([0, NS]), values, np.array([NS // 4]))
    np.testing.assert_allclose(out, [[0.5, 1.5]])


# -- messages ---------------------------------------------------------------------------------


def test_image_encodings_and_row_padding():
    rgb = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    for enc, pixels in (("rgb8", rgb), ("bgr8", rgb[:, :, ::-1])):
        padded = np.zeros((2, 12), np.uint8)  # step 12 > 3 * 3: padding at each row's end
        padded[:, :9] = pixels.reshape(2, 9)
        msg = bagkit.image_msg(0, rgb, "rgb8")
        msg = type(msg)(
            header=msg.header,
            height=2,
            width=3,
            encoding=enc,
            is_bigendian=0,
            step=12,
            data=padded.reshape(-1),
        )
        np.testing.assert_array_equal(messages.image_rgb(msg, "/img"), rgb)
    mono = type(msg)(
        header=msg.header,
        height=1,
        width=2,
        encoding="mono8",
        is_bigendian=0,
        step=2,
        data=np.array([7, 9], np.uint8),
    )
    np.testing.assert_array_equal(messages.image_rgb(mono, "/img"), [[[7, 7, 7], [9, 9, 9]]])
    depth = type(msg)(
        header=msg.header,
        height=1,
        width=1,
        encoding="16UC1",
        is_bigendian=0,
        step=2,
        data=np.zeros(2, np.uint8),
    )
    with pytest.raises(DatasetError, match=r"/img: image encoding '16UC1' is not supported"):
        messages.image_rgb(depth, "/img")
    short = type(msg)(
        header=msg.header,
        height=2,
        width=3,
        encoding="rgb8",
        is_bigendian=0,
        step=9,
        data=np.zeros(10, np.uint8),
    )
    with pytest.raises(DatasetError, match=r"needs 18 bytes, the message has 10"):
        messages.image_rgb(short, "/img")


def test_compressed_image_that_is_not_an_image():
    msg = bagkit.compressed_msg(0, np.zeros((2, 2, 3), np.uint8))
    bad = type(msg)(header=msg.header, format="jpeg", data=np.arange(20, dtype=np.uint8))
    with pytest.raises(DatasetError, match=r"/img: cannot decode the compressed image \(format"):
        messages.compressed_rgb(bad, "/img")


def test_cloud_drops_points_without_depth_and_unpacks_colours():
    xyz = np.array([[0.1, 0.2, 0.3], [1.0, -1.0, 2.0]])
    rgb = np.array([[1.0, 0.0, 0.5], [0.2, 0.4, 0.6]])
    got_xyz, got_rgb = messages.cloud_points(bagkit.cloud_msg(0, "cam", xyz, rgb), "/cloud")
    # The message holds float32: each coordinate within u₃₂ of itself; a colour k/255 is
    # rounded to float64, then to float32.
    np.testing.assert_allclose(got_xyz, xyz, rtol=U32, atol=0)
    np.testing.assert_allclose(got_rgb, np.round(rgb * 255) / 255, rtol=U32 + 2 * U64, atol=0)
    assert got_rgb.dtype == np.float32


def test_cloud_without_colour_is_an_error():
    msg = bagkit.cloud_msg(0, "cam", np.zeros((1, 3)), np.zeros((1, 3)))
    fields = [f for f in msg.fields if f.name != "rgb"]
    bare = type(msg)(
        header=msg.header,
        height=1,
        width=msg.width,
        fields=fields,
        is_bigendian=False,
        point_step=16,
        row_step=msg.row_step,
        data=msg.data,
        is_dense=False,
    )
    with pytest.raises(
        DatasetError,
        match=r"/cloud: point cloud fields are \['x', 'y', 'z'\]; "
        r"expected x, y, z and rgb or rgba",
    ):
        messages.cloud_points(bare, "/cloud")


def test_header_stamp_read_without_deserialising():
    raw = bagkit.STORE.serialize_cdr(
        bagkit.image_msg(1_234_567_890_123, np.zeros((1, 1, 3), np.uint8)), "sensor_msgs/msg/Image"
    )
    assert messages.header_stamp_ns(raw) == 1_234_567_890_123


def test_type_names():
    assert messages.normalize_type("geometry_msgs/PoseStamped") == messages.POSE_STAMPED
    assert messages.normalize_type(messages.POSE_STAMPED) == messages.POSE_STAMPED
