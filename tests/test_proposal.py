"""The landmark proposer (dkmp.perception.proposal) on simulated scenes of both scenarios, its
interface,
and the scene .npz of ``dkmp predict --propose --cloud``.

The error bounds are stated here and come from ``python -m dkmp.experiments.proposal_eval`` on the
full
simulated datasets (252 phantom and 270 ex vivo scenes; docs/proposal.md): a confident proposal
lies within the larger of the two scenarios' 95th percentiles of confident proposals, rounded up;
the median over a few scenes within about twice the measured median of all proposals.
"""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest

from dkmp.errors import InputError, OutputExistsError
from dkmp.landmarks import LANDMARK_NAMES
from dkmp.perception.proposal import (
    DEFAULT_CONFIDENCE_THRESHOLD,
    GeometricProposer,
    LandmarkProposal,
    LandmarkProposer,
    PointSegmenter,
    Proposal,
    Viewpoint,
    load_cloud_npz,
    point_labels,
    propose_landmarks,
    save_cloud_npz,
)

SCENARIOS = ("phantom", "ex-vivo")
MM = 1000.0

#: A confident proposal (confidence >= threshold) is at most this far from the exact landmark
#: (mm). Measured p95 of the confident ones: start 2.0 / 2.3, left 5.1 / 8.3, right 4.4 / 5.8,
#: next 1.2 / 1.4, grasp 2.4 / 2.3 (phantom / ex vivo).
CONFIDENT_BOUND_MM = {"start": 2.5, "left": 8.5, "right": 6.0, "next": 1.5, "grasp": 2.5}
#: Median over the scenes of every proposal, confident or not (mm). Measured medians: left
#: 2.8 / 2.9, right 1.7 / 1.9, next 0.5 / 0.6, grasp 1.2 / 1.3 (the start, proposed from a folded
#: flap after the first retraction, is checked on the first scene of the surgery only).
MEDIAN_BOUND_MM = {"left": 6.0, "right": 4.0, "next": 1.5, "grasp": 2.5}


# -- simulated scenes ---------------------------------------------------------------------------


class Scene:
    """One simulated scene with its labels per point and the exact landmarks."""

    def __init__(self, demo, camera) -> None:
        self.demo = demo
        self.camera = camera
        self.cloud = demo.point_cloud
        self.labels = point_labels(demo.point_cloud, demo.segmentation, camera)
        self.exact = demo.landmarks_exact
        self.step = demo.extra["step"]


@pytest.fixture(scope="module")
def scenes() -> dict[str, list[Scene]]:
    """Three scenes of each scenario: the first three retractions of one simulated surgery
    (about 4 s each scenario)."""
    pytest.importorskip("mujoco")
    import dkmp.sim  # noqa: F401  (headless MuJoCo first)
    from dkmp.experiments.proposal_eval import camera_from_metadata
    from dkmp.sim.generate import generate_dataset

    out = {}
    for scenario in SCENARIOS:
        data = generate_dataset(scenario, 3, seed=7, n_workers=1, progress=False)
        camera = camera_from_metadata(data.metadata)
        out[scenario] = [Scene(d, camera) for d in data.demos]
    return out


def _errors_mm(proposal: Proposal, exact: np.ndarray) -> np.ndarray:
    return np.linalg.norm(proposal.positions - exact, axis=1) * MM


def _drop(scene: Scene, *objects: str) -> tuple[np.ndarray, np.ndarray]:
    """The scene's cloud and labels without the points of ``objects`` (simulator names)."""
    from dkmp.sim.objects import OBJECT_IDS

    keep = ~np.isin(scene.labels, [OBJECT_IDS[o] for o in objects])
    return scene.cloud[keep], scene.labels[keep]


# -- error within the stated bounds ---------------------------------------------------------------


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_confident_proposals_within_bounds(scenes, scenario):
    proposer = GeometricProposer()
    n_confident = 0
    for scene in scenes[scenario]:
        proposal = proposer.propose(scene.cloud, scene.demo.segmentation, scene.camera)
        assert proposal.labels_from == "segmentation image"
        err = _errors_mm(proposal, scene.exact)
        for k, name in enumerate(LANDMARK_NAMES):
            if proposal.landmarks[k].confidence >= proposal.threshold:
                n_confident += 1
                assert err[k] <= CONFIDENT_BOUND_MM[name], (scenario, scene.step, name, err[k])
    assert n_confident >= 10  # of 15: most of them are confident


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_median_error_within_bounds(scenes, scenario):
    proposer, sc = GeometricProposer(), scenes[scenario]
    errors = np.stack(
        [_errors_mm(proposer.propose(s.cloud, s.labels, s.camera), s.exact) for s in sc]
    )
    assert np.isfinite(errors[:, 1:]).all()  # every scene has a proposal for all but the start
    for k, name in enumerate(LANDMARK_NAMES[1:], start=1):
        assert np.median(errors[:, k]) <= MEDIAN_BOUND_MM[name], (scenario, name, errors[:, k])
    # The first retraction of the surgery: the gallbladder lies in its bed, the start is seen.
    first = scenes[scenario][0]
    assert first.step == 0
    assert errors[0, 0] <= CONFIDENT_BOUND_MM["start"]
    # ... better than the simulated surgeon's clicks for the tool tips.
    clicked = np.linalg.norm(first.demo.landmarks - first.exact, axis=1) * MM
    assert errors[0, 3] < clicked[3] and errors[0, 4] < clicked[4]


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_first_scene_needs_no_click(scenes, scenario):
    scene = scenes[scenario][0]
    proposal = GeometricProposer().propose(scene.cloud, scene.labels, scene.camera)
    assert proposal.low_confidence() == []
    assert [p.source for p in proposal.landmarks] == ["neck", "line", "line", "tip", "tip"]
    assert (proposal.confidences >= 0.7).all()
    np.testing.assert_array_equal(proposal.as_landmarks().as_array(), proposal.positions)


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_start_of_a_folded_flap_is_left_to_the_surgeon(scenes, scenario):
    """After the first retraction the freed flap is lifted and folded: nothing marks the
    start; the one confirmed at the first retraction is carried over."""
    proposer = GeometricProposer()
    for scene in scenes[scenario][1:]:
        proposal = proposer.propose(scene.cloud, scene.labels, scene.camera)
        start = proposal["start"]
        assert start.source == "folded-flap"
        assert start.confidence < DEFAULT_CONFIDENCE_THRESHOLD
        assert "start" in proposal.low_confidence()
        known = scenes[scenario][0].exact[0]
        carried = proposer.propose(scene.cloud, scene.labels, scene.camera, known={"start": known})
        assert carried["start"].source == "known" and carried["start"].confidence == 1.0
        np.testing.assert_array_equal(carried["start"].position, known)
        assert "start" not in carried.low_confidence()


# -- confidence falls when the evidence goes ------------------------------------------------------


@pytest.mark.parametrize("scenario", SCENARIOS)
@pytest.mark.parametrize(
    ("hidden", "landmarks", "source", "max_confidence", "max_error_mm"),
    [
        (("grasper_tip",), ("grasp",), "shaft", 0.3, 5.0),  # extrapolated along the shaft
        (("grasper_tip", "grasper"), ("grasp",), "none", 0.0, None),
        (("instrument_tip",), ("next",), "shaft", 0.3, 10.0),
        (("instrument_tip", "instrument"), ("next",), "none", 0.0, None),
        (("dissection_line",), ("left", "right"), "none", 0.0, None),
        (("gallbladder",), ("start",), "none", 0.0, None),
        (("liver",), ("start",), "none", 0.0, None),
    ],
)
def test_missing_object_lowers_confidence(
    scenes, scenario, hidden, landmarks, source, max_confidence, max_error_mm
):
    scene = scenes[scenario][0]  # every landmark confident with everything seen
    cloud, labels = _drop(scene, *hidden)
    proposal = GeometricProposer().propose(cloud, labels, scene.camera)
    err = _errors_mm(proposal, scene.exact)
    for name in landmarks:
        p = proposal[name]
        assert p.source == source and p.confidence <= max_confidence, (name, p)
        assert name in proposal.low_confidence()
        assert "click" in p.reason
        if max_error_mm is None:
            assert p.position is None
        else:
            assert err[LANDMARK_NAMES.index(name)] <= max_error_mm
    for name in set(LANDMARK_NAMES) - set(landmarks) - {"left", "right"}:
        if not {"liver"} & set(hidden):
            assert name not in proposal.low_confidence(), (name, proposal[name])


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_tool_over_a_line_end_makes_it_a_candidate(scenes, scenario):
    """A tool held over the left end of the line: the line points behind it are not measured,
    and what lies beyond the visible end is not seen, so the end is only a candidate."""
    from dkmp.sim.objects import OBJECT_IDS

    scene = scenes[scenario][0]
    origin = np.asarray(scene.camera.position)
    left = scene.exact[1]
    depth = np.linalg.norm(left - origin)
    u = (left - origin) / depth
    rel = scene.cloud[:, :3] - origin
    along = rel @ u
    behind = (np.linalg.norm(rel - along[:, None] * u, axis=1) < 0.004) & (along > depth - 0.03)
    rng = np.random.default_rng(0)
    a = np.cross(u, [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(u, a)
    r, t = 0.004 * np.sqrt(rng.random(60)), rng.random(60) * 2 * np.pi
    disc = (left - 0.03 * u) + r[:, None] * (np.cos(t)[:, None] * a + np.sin(t)[:, None] * b)
    cloud = np.r_[scene.cloud[~behind], np.c_[disc, np.full((60, 3), 0.6)]]
    labels = np.r_[scene.labels[~behind], np.full(60, OBJECT_IDS["instrument"])]
    proposal = GeometricProposer().propose(cloud, labels, scene.camera)
    assert behind.sum() > 50
    assert proposal["left"].confidence == 0.4
    assert "covered by a tool" in proposal["left"].reason
    assert proposal.low_confidence() == ["left"]


# -- the camera: full, by position only, or none --------------------------------------------------


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_viewpoint_is_enough_with_labels_per_point(scenes, scenario):
    proposer = GeometricProposer()
    for scene in scenes[scenario]:
        full = proposer.propose(scene.cloud, scene.demo.segmentation, scene.camera)
        by_point = proposer.propose(scene.cloud, scene.labels, scene.camera)
        view = proposer.propose(scene.cloud, scene.labels, Viewpoint(scene.camera.position))
        np.testing.assert_array_equal(full.positions, by_point.positions)
        np.testing.assert_array_equal(view.positions, by_point.positions)
        np.testing.assert_array_equal(view.confidences, by_point.confidences)
        assert (full.labels_from, view.labels_from) == ("segmentation image", "point labels")


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_without_camera_lines_of_sight_are_vertical(scenes, scenario):
    scene = scenes[scenario][0]
    proposal = GeometricProposer().propose(scene.cloud, scene.labels, None)
    err = _errors_mm(proposal, scene.exact)
    # The tips' caps are seen obliquely, so the vertical guess costs up to about a millimetre.
    assert err[3] <= 2.0 and err[4] <= 2.0
    assert proposal["next"].confidence >= 0.9 and proposal["grasp"].confidence >= 0.9
    assert err[0] <= CONFIDENT_BOUND_MM["start"]


def test_segmentation_image_needs_a_full_camera(scenes):
    scene = scenes["phantom"][0]
    seg = scene.demo.segmentation
    with pytest.raises(InputError, match="camera: a segmentation image"):
        GeometricProposer().propose(scene.cloud, seg, Viewpoint(scene.camera.position))
    with pytest.raises(InputError, match="camera: a segmentation image"):
        GeometricProposer().propose(scene.cloud, seg, None)


def test_bad_cameras_and_labels_are_named():
    cloud = np.zeros((4, 6))
    with pytest.raises(InputError, match="camera position"):
        Viewpoint((0.0, np.nan, 0.3))
    with pytest.raises(InputError, match="camera: expected a Camera or a Viewpoint"):
        GeometricProposer().propose(cloud, np.zeros(4, int), object())
    with pytest.raises(InputError, match="one integer label per cloud point"):
        GeometricProposer().propose(cloud, np.zeros(3, int))
    with pytest.raises(InputError, match="expected shape \\(P, 6\\)"):
        GeometricProposer().propose(np.zeros((4, 3)))


def test_no_labels_leaves_everything_to_the_surgeon(scenes):
    scene = scenes["ex-vivo"][0]
    proposal = GeometricProposer().propose(scene.cloud, None, scene.camera)
    assert proposal.labels_from == "none"
    assert proposal.low_confidence() == list(LANDMARK_NAMES)
    assert np.isnan(proposal.positions).all() and (proposal.confidences == 0).all()
    with pytest.raises(InputError, match="the surgeon has to click it"):
        proposal.as_landmarks()
    # The surgeon's clicks fill it in.
    clicked = proposal.with_positions(dict(zip(LANDMARK_NAMES, scene.demo.landmarks, strict=True)))
    np.testing.assert_array_equal(clicked, scene.demo.landmarks)


# -- the interface ------------------------------------------------------------------------------


class _TruthSegmenter:
    """A stand-in for a learned segmenter: the simulator's labels, looked up by point."""

    def __init__(self, cloud: np.ndarray, labels: np.ndarray) -> None:
        self._labels = {tuple(p): int(lab) for p, lab in zip(cloud[:, :3], labels, strict=True)}

    def segment(self, cloud):
        labels = np.array([self._labels[tuple(p)] for p in cloud[:, :3]])
        return labels, np.ones(len(labels))


class _FixedProposer:
    """A stand-in for a learned landmark detector behind LandmarkProposer."""

    name = "fixed"

    def __init__(self, positions: np.ndarray, confidence: float) -> None:
        self.positions, self.confidence, self.calls = positions, confidence, 0

    def propose(self, cloud, segmentation_labels=None, camera=None):
        self.calls += 1
        return Proposal(
            tuple(
                LandmarkProposal(n, p, self.confidence, "detector", "tip")
                for n, p in zip(LANDMARK_NAMES, self.positions, strict=True)
            ),
            proposer=self.name,
        )


def test_a_segmenter_plugs_into_the_geometric_proposer(scenes):
    scene = scenes["phantom"][0]
    segmenter = _TruthSegmenter(scene.cloud, scene.labels)
    assert isinstance(segmenter, PointSegmenter)
    proposer = GeometricProposer(segmenter=segmenter)
    proposal = proposer.propose(scene.cloud, None, scene.camera)
    assert proposal.labels_from == "segmenter"
    reference = GeometricProposer().propose(scene.cloud, scene.labels, scene.camera)
    np.testing.assert_array_equal(proposal.positions, reference.positions)


def test_a_bad_segmenter_is_refused():
    with pytest.raises(InputError, match="segmenter: expected an object with segment"):
        GeometricProposer(segmenter=object())

    class Short:
        def segment(self, cloud):
            return np.zeros(len(cloud) - 1, int), np.ones(len(cloud) - 1)

    with pytest.raises(InputError, match="segmenter: returned labels of shape"):
        GeometricProposer(segmenter=Short()).propose(np.zeros((5, 6)))


def test_a_custom_proposer_plugs_in(scenes):
    from dkmp.experiments.proposal_eval import corrections, proposal_errors, run_proposer

    demos = [s.demo for s in scenes["phantom"]]
    exact = _FixedProposer(demos[0].landmarks_exact, 0.8)
    assert isinstance(exact, LandmarkProposer)
    assert isinstance(GeometricProposer(), LandmarkProposer)
    proposal = propose_landmarks(demos[0].point_cloud, proposer=exact)
    assert proposal.proposer == "fixed" and proposal.low_confidence() == []
    np.testing.assert_array_equal(proposal.as_landmarks().as_array(), demos[0].landmarks_exact)
    # The evaluation takes it as it takes the geometric one.
    run = run_proposer(demos[:1], scenes["phantom"][0].camera, exact)
    errors = proposal_errors(demos[:1], run.proposals)
    assert all(errors[n]["all"]["median_mm"] == 0.0 for n in LANDMARK_NAMES)
    unsure = _FixedProposer(demos[0].landmarks_exact, 0.2)
    assert corrections(run_proposer(demos[:1], None, unsure).proposals)["mean"] == 5.0


def test_proposal_to_dict_and_table(scenes):
    scene = scenes["phantom"][1]
    proposal = GeometricProposer().propose(scene.cloud, scene.labels, scene.camera)
    d = json.loads(json.dumps(proposal.to_dict()))
    assert d["low_confidence"] == proposal.low_confidence()
    assert set(d["landmarks"]) == set(LANDMARK_NAMES)
    assert d["landmarks"]["start"]["source"] == "folded-flap"
    lines = proposal.table().splitlines()
    assert len(lines) == 6
    for name, line in zip(LANDMARK_NAMES, lines[1:], strict=True):
        assert line.split()[0] == name
        assert ("CLICK" in line) == (name in proposal.low_confidence())
    # A stricter threshold asks for more clicks.
    strict = GeometricProposer(threshold=0.99).propose(scene.cloud, scene.labels, scene.camera)
    assert strict.low_confidence() == list(LANDMARK_NAMES)
    np.testing.assert_array_equal(strict.positions, proposal.positions)


# -- the scene .npz (dkmp predict --propose --cloud) ---------------------------------------------


@pytest.fixture()
def small_scene() -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(1)
    cloud = np.c_[rng.normal(0, 0.02, (50, 3)), rng.random((50, 3))]
    return cloud, rng.integers(0, 9, 50)


def test_npz_round_trip(tmp_path, small_scene):
    cloud, labels = small_scene
    path = tmp_path / "scene.npz"
    save_cloud_npz(path, cloud, labels, (0.0, -0.205, 0.27))
    got_cloud, got_labels, camera = load_cloud_npz(path)
    np.testing.assert_array_equal(got_cloud, cloud.astype(np.float32).astype(float))
    assert got_cloud.dtype == np.float64 and got_labels.dtype == np.int64
    np.testing.assert_array_equal(got_labels, labels)
    assert camera == Viewpoint((0.0, -0.205, 0.27))
    with np.load(path) as npz:  # the stored types
        assert {k: npz[k].dtype.name for k in npz.files} == {
            "cloud": "float32",
            "labels": "int32",
            "camera_position": "float64",
        }
    # Only the cloud is required.
    save_cloud_npz(tmp_path / "bare.npz", cloud)
    got_cloud, got_labels, camera = load_cloud_npz(tmp_path / "bare.npz")
    assert got_labels is None and camera is None and got_cloud.shape == (50, 6)


def test_npz_round_trip_proposes_the_same(tmp_path, scenes):
    scene = scenes["ex-vivo"][0]
    path = tmp_path / "scene.npz"
    save_cloud_npz(path, scene.cloud, scene.labels, scene.camera.position)
    cloud, labels, camera = load_cloud_npz(path)
    proposer = GeometricProposer()
    direct = proposer.propose(scene.cloud, scene.labels, scene.camera)
    # The file keeps every number: the same computation on the same numbers.
    np.testing.assert_array_equal(
        proposer.propose(cloud, labels, camera).positions, direct.positions
    )


def test_npz_is_not_overwritten_without_force(tmp_path, small_scene):
    cloud, labels = small_scene
    path = tmp_path / "scene.npz"
    save_cloud_npz(path, cloud)
    with pytest.raises(OutputExistsError):
        save_cloud_npz(path, cloud, labels)
    assert load_cloud_npz(path)[1] is None  # the first file is left as it was
    save_cloud_npz(path, cloud, labels, force=True)
    np.testing.assert_array_equal(load_cloud_npz(path)[1], labels)


def test_npz_write_refuses_bad_arrays(tmp_path, small_scene):
    cloud, labels = small_scene
    path = tmp_path / "scene.npz"
    with pytest.raises(InputError, match="labels: expected one integer label per point"):
        save_cloud_npz(path, cloud, labels[:-1])
    with pytest.raises(InputError, match="camera position"):
        save_cloud_npz(path, cloud, labels, (0.0, 0.1))
    with pytest.raises(InputError, match="cloud: point 3 is not finite"):
        save_cloud_npz(path, np.where(np.arange(50)[:, None] == 3, np.nan, cloud))
    assert not path.exists()


def _write_npz(path, **arrays) -> None:
    with open(path, "wb") as f:
        np.savez(f, **arrays)


def _bad_npz_cases(cloud: np.ndarray, labels: np.ndarray):
    nan = cloud.copy()
    nan[7, 2] = np.nan
    return {
        "not a zip": (None, "not a readable .npz file"),
        "missing cloud": ({"labels": labels}, "no array 'cloud' \\(P, 6\\)"),
        "unknown array": ({"cloud": cloud, "colour": cloud}, "unknown array\\(s\\) colour.npy"),
        "pickled objects": (
            {"cloud": np.array([{"x": 1}] * 6, dtype=object).reshape(1, 6)},
            "array 'cloud' holds Python objects; expected numbers",
        ),
        "cloud (P, 3)": ({"cloud": cloud[:, :3]}, "'cloud' must be numbers of shape \\(P, 6\\)"),
        "cloud of text": ({"cloud": cloud.astype(str)}, "'cloud' must be numbers"),
        "labels per pixel": (
            {"cloud": cloud, "labels": labels.reshape(5, 10)},
            "'labels' must be one integer per point, shape \\(50,\\)",
        ),
        "float labels": (
            {"cloud": cloud, "labels": labels.astype(float)},
            "'labels' must be one integer per point",
        ),
        "camera (2,)": (
            {"cloud": cloud, "camera_position": np.zeros(2)},
            "'camera_position' must be 3 numbers",
        ),
        "camera NaN": (
            {"cloud": cloud, "camera_position": np.array([0.0, np.nan, 0.3])},
            "camera position: expected 3 finite numbers",
        ),
        "NaN in cloud": ({"cloud": nan}, "'cloud': point 7 is not finite"),
        "empty cloud": ({"cloud": np.zeros((0, 6))}, "'cloud' holds 0 points; expected 1\\.\\."),
        # (read with max_points=40)
        "too many points": ({"cloud": cloud}, "'cloud' holds 50 points; expected 1\\.\\.40"),
    }


@pytest.mark.parametrize(
    "case",
    list(_bad_npz_cases(np.zeros((50, 6)), np.zeros(50, int))),
)
def test_bad_npz_is_named(tmp_path, small_scene, case):
    cloud, labels = small_scene
    arrays, expected = _bad_npz_cases(cloud, labels)[case]
    path = tmp_path / "bad.npz"
    if arrays is None:
        path.write_text("cloud = [[0, 0, 0, 1, 1, 1]]\n")
    else:
        _write_npz(path, **arrays)
    with pytest.raises(InputError, match=expected) as info:
        load_cloud_npz(path, max_points=40 if case == "too many points" else 1000)
    assert str(info.value).startswith(str(path))


def test_npz_corrupt_header_is_named(tmp_path):
    path = tmp_path / "bad.npz"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("cloud.npy", b"\x93NUMPY\x01\x00garbage")
    with pytest.raises(InputError, match="a corrupt .npy header") as info:
        load_cloud_npz(path)
    assert str(info.value).startswith(str(path))
