"""The simulated Panda: model vs datasheet, tracking, joint limits, wrist wrench, placement."""

from __future__ import annotations

import numpy as np
import pytest

import dkmp.sim  # noqa: F401  (sets the headless MUJOCO_GL default before MuJoCo loads)

mujoco = pytest.importorskip("mujoco")

from dkmp.errors import InputError  # noqa: E402
from dkmp.robot import kinematics as pk  # noqa: E402
from dkmp.sim import panda as sp  # noqa: E402
from dkmp.sim import panda_scene as scene_panda  # noqa: E402

#: A grasping point of the gallbladder scenes.
GRASP = np.array([0.0, -0.02, 0.0])
EULER = mujoco.mjtIntegrator.mjINT_EULER
DISCRETE = mujoco.mjtIntegrator.mjINT_DISCRETE


def make_panda(
    integrator=EULER,
    timestep: float = 0.002,
    gravity: bool = True,
    config: sp.ControllerConfig | None = None,
    spec=None,
) -> sp.SimPanda:
    """A Panda at the recommended scene base pose, its tip at :data:`GRASP`."""
    spec = mujoco.MjSpec() if spec is None else spec
    spec.option.timestep = timestep
    spec.option.integrator = integrator
    spec.option.gravity = (0.0, 0.0, -9.81) if gravity else (0.0, 0.0, 0.0)
    handle = sp.add_panda(spec, scene_panda.BASE_POSITION, sp.rotation_z(scene_panda.BASE_YAW))
    model = spec.compile()
    data = mujoco.MjData(model)
    config = config or sp.ControllerConfig(control_period=timestep)
    panda = sp.SimPanda(model, data, handle, config)
    panda.set_configuration(handle.initial_configuration(GRASP, scene_panda.TOOL_AXIS))
    return panda


def retraction_path(s: np.ndarray, start: np.ndarray = GRASP) -> np.ndarray:
    """A curved retraction from ``start`` (s = 0) to 80 mm away (s = 1), shape (..., 3).

    Lateral (to the right, easing in), cranial (steady) and ventral (first, then levelling off):
    stretch, then follow the gallbladder's curvature.
    """
    s = np.asarray(s, dtype=float)[..., None]
    offset = np.concatenate(
        [0.035 * np.sin(np.pi * s / 2) ** 2, 0.05 * s, 0.045 * (1 - (1 - s) ** 2)], axis=-1
    )
    return start + offset


def minimum_jerk(tau: float) -> float:
    tau = min(max(tau, 0.0), 1.0)
    return 10 * tau**3 - 15 * tau**4 + 6 * tau**5


# --- the model -------------------------------------------------------------------------------


def test_mujoco_model_matches_numpy_kinematics():
    spec = mujoco.MjSpec()
    handle = sp.add_panda(spec)
    model = spec.compile()
    data = mujoco.MjData(model)
    panda = sp.SimPanda(model, data, handle)
    sensor = model.site(handle.sensor_site).id
    panda.set_configuration(np.array(pk.Q_READY))
    # The published check point, in the compiled model.
    np.testing.assert_allclose(data.site_xpos[sensor], (0.3069, 0.0, 0.5903), atol=1e-3)
    # Random configurations at a turned, shifted base: flange and tip agree to 1 mm (in fact to
    # rounding).
    spec = mujoco.MjSpec()
    base = np.array([0.3, -0.2, 0.1])
    handle = sp.add_panda(spec, base, sp.rotation_z(0.7))
    model = spec.compile()
    data = mujoco.MjData(model)
    panda = sp.SimPanda(model, data, handle)
    rng = np.random.default_rng(0)
    worst = 0.0
    for q in rng.uniform(pk.PANDA_LIMITS.lower(0.1), pk.PANDA_LIMITS.upper(0.1), (20, 7)):
        panda.set_configuration(q)
        flange = handle.base_transform @ pk.forward_kinematics(q)
        tip = handle.tip_pose(q)
        worst = max(
            worst, np.linalg.norm(data.site_xpos[model.site(handle.sensor_site).id] - flange[:3, 3])
        )
        position, rotation = panda.tip_pose()
        worst = max(worst, np.linalg.norm(position - tip[:3, 3]))
        # Two float64 chains of ten transforms (MuJoCo's quaternions, numpy's matrices) of
        # links under 1 m: some 1e-14 apart; 1e-9 leaves room, a wrong link is off by mm.
        np.testing.assert_allclose(rotation, tip[:3, :3], atol=1e-9)
    assert worst < 1e-9


def test_model_limits_are_the_datasheet_values():
    spec = mujoco.MjSpec()
    handle = sp.add_panda(spec)
    model = spec.compile()
    lim = pk.PANDA_LIMITS
    joints = [model.joint(n).id for n in handle.joints]
    acts = [model.actuator(n).id for n in handle.actuators]
    np.testing.assert_array_equal(model.jnt_range[joints, 0], lim.q_min)
    np.testing.assert_array_equal(model.jnt_range[joints, 1], lim.q_max)
    assert model.jnt_limited[joints].all()
    tau = np.asarray(lim.tau_max)
    np.testing.assert_array_equal(model.actuator_forcerange[acts], np.stack([-tau, tau], 1))
    np.testing.assert_array_equal(model.jnt_actfrcrange[joints], np.stack([-tau, tau], 1))
    assert model.actuator_forcelimited[acts].all()
    assert model.jnt_actgravcomp[joints].all()
    # Gravity compensation on every moving body of the arm and tool.
    bodies = [model.body(n).id for n in (*handle.links, handle.tool_body, handle.tip_body)]
    np.testing.assert_array_equal(model.body_gravcomp[bodies], 1.0)
    # The grasper: a 5 mm shaft of laparoscopic length.
    assert 0.30 <= handle.tool.shaft_length <= 0.36
    assert handle.tool.shaft_radius == pytest.approx(0.0025)


def test_coexists_with_a_degree_scene_and_a_second_arm():
    # MJCF's default angle unit is degrees; the arm keeps its radians, and names are prefixed.
    spec = mujoco.MjSpec.from_string(
        """<mujoco><compiler autolimits="true"/><worldbody>
        <body name="grasper_tip"><joint name="hinge" range="-90 90"/><geom size="0.01"/></body>
        <body name="link1"><geom size="0.01"/></body></worldbody></mujoco>"""
    )
    left = sp.add_panda(spec, (-0.8, 0.0, 0.0), prefix="left_")
    right = sp.add_panda(spec, (0.8, 0.0, 0.0), sp.rotation_z(np.pi), prefix="right_")
    model = spec.compile()
    # MuJoCo's conversion and numpy's: x · π / 180 either way, an ulp or two apart.
    np.testing.assert_allclose(model.joint("hinge").range, np.radians([-90, 90]))
    for handle in (left, right):
        np.testing.assert_allclose(model.joint(handle.joints[3]).range, (-3.0718, -0.0698))
        assert model.body(handle.tip_body).name.startswith(handle.prefix)
    data = mujoco.MjData(model)
    sp.SimPanda(model, data, right).set_configuration(np.array(pk.Q_READY))
    # The right arm faces -x: its ready-pose flange is 0.3069 m towards the world origin.
    flange = data.site_xpos[model.site(right.sensor_site).id]
    np.testing.assert_allclose(flange, (0.8 - 0.3069, 0.0, 0.5903), atol=1e-3)


# --- control ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("integrator", "timestep"), [(EULER, 0.002), (DISCRETE, 0.004)], ids=["euler-2ms", "disc-4ms"]
)
def test_tip_tracks_a_retraction_path(integrator, timestep):
    panda = make_panda(integrator, timestep)
    # From where the tip is (the IK placed it within 10 um of the grasp): a jump, however
    # small, would jerk the tool and show on the wrist (0.63 N per m/s^2).
    start, start_rotation = panda.tip_pose()
    samples = retraction_path(np.linspace(0.0, 1.0, 2001), start)
    length = np.linalg.norm(np.diff(samples, axis=0), axis=1).sum()
    assert 0.060 <= length <= 0.090
    duration = 6.5  # minimum jerk in s: a peak tip speed of 25.5 mm/s
    period = panda.control_period
    steps = int(round(duration / period))
    errors, speeds, clearance, cmd_clearance, wrist = [], [], [], [], []
    previous = panda.tip_pose()[0]
    for k in range(steps + int(0.5 / period)):
        target = retraction_path(minimum_jerk((k + 1) * period / duration), start)
        panda.command(target)
        panda.step()
        position, rotation = panda.tip_pose()
        errors.append(np.linalg.norm(position - target))
        wrist.append(np.linalg.norm(panda.wrench()[0]))
        speeds.append(np.linalg.norm(position - previous) / period)
        previous = position
        clearance.append(pk.PANDA_LIMITS.clearance(panda.joint_positions()).min())
        cmd_clearance.append(pk.PANDA_LIMITS.clearance(panda.commanded_joint_positions()).min())
        assert not panda.health().near_limit
    assert 0.010 <= max(speeds) <= 0.030
    assert max(errors) < 0.002  # measured: 0.05 mm (Euler, 2 ms), 0.11 mm (discrete, 4 ms)
    assert errors[-1] < 1e-4
    # Moving freely, the wrist reads only the tool's inertia (not compensated): near zero.
    assert max(wrist) < 0.02
    assert min(clearance) > 0 and min(cmd_clearance) >= panda.config.limit_margin
    # The tool orientation was held.
    _, rotation = panda.tip_pose()
    assert np.linalg.norm(pk.rotation_vector(rotation @ start_rotation.T)) < 1e-3
    assert panda.health().ok


def test_position_only_control_tracks_too():
    panda = make_panda(config=sp.ControllerConfig(hold_orientation=False))
    duration, period = 3.0, panda.control_period
    worst = 0.0
    for k in range(int(duration / period)):
        target = retraction_path(0.5 * minimum_jerk((k + 1) * period / duration))
        panda.command(target)
        panda.step()
        worst = max(worst, np.linalg.norm(panda.tip_pose()[0] - target))
    assert worst < 0.002


def test_unreachable_target_stops_at_the_margin_and_reports_it():
    panda = make_panda()
    margin = panda.config.limit_margin
    target = GRASP + (0.0, 0.0, -1.0)  # a metre below the table
    panda.command(target)
    hard, commanded = [], []
    for _ in range(3000):
        panda.step()
        hard.append(pk.PANDA_LIMITS.clearance(panda.joint_positions()).min())
        commanded.append(pk.PANDA_LIMITS.clearance(panda.commanded_joint_positions()).min())
    health = panda.health()
    # The command never crosses the margin (clipped to it: roundings of ~3 rad, ~1e-15).
    assert min(commanded) >= margin - 1e-12
    assert min(hard) > 0.0  # the arm never reaches a datasheet limit
    assert health.near_limit and health.clamped and not health.ok
    assert health.joints_near_limit
    assert health.goal_distance > 0.3 and np.linalg.norm(panda.tip_pose()[0] - target) > 0.3
    assert health.torque_ratio <= 1.0
    # It has stopped short: the tip no longer moves.
    before = panda.tip_pose()[0]
    panda.step(100)
    assert np.linalg.norm(panda.tip_pose()[0] - before) < 1e-3


def test_distant_goal_is_approached_at_the_speed_limit():
    panda = make_panda()
    goal = GRASP + (0.0, 0.05, 0.05)
    panda.command(goal)
    # Speeding up at 1 m/s^2 takes 0.1 s; then it cruises at max_speed.
    panda.step(int(0.2 / panda.control_period))
    start = panda.tip_pose()[0]
    panda.step(int(0.2 / panda.control_period))
    travelled = np.linalg.norm(panda.tip_pose()[0] - start)
    assert travelled == pytest.approx(panda.config.max_speed * 0.2, rel=0.03)
    panda.step(int(1.0 / panda.control_period))
    assert np.linalg.norm(panda.tip_pose()[0] - goal) < 1e-4


# --- the wrist force-torque sensor -----------------------------------------------------------


def test_free_tool_reads_zero_at_rest():
    panda = make_panda()
    panda.step(int(0.5 / panda.control_period))
    for frame in ("world", "sensor"):
        force, torque = panda.wrench(frame)
        assert np.linalg.norm(force) < 1e-3
        assert np.linalg.norm(torque) < 1e-3
    # Without the compensation the sensor would read the tool's weight (0.63 kg).
    raw = panda.data.sensordata[panda.model.sensor(panda.handle.force_sensor).adr[0] :][:3]
    assert np.linalg.norm(raw) == pytest.approx(0.631 * 9.81, rel=1e-3)


@pytest.mark.parametrize(
    ("integrator", "timestep"), [(EULER, 0.002), (DISCRETE, 0.004)], ids=["euler-2ms", "disc-4ms"]
)
def test_known_external_force_is_read(integrator, timestep):
    panda = make_panda(integrator, timestep)
    model, data, handle = panda.model, panda.data, panda.handle
    force = np.array([1.5, -2.0, 3.0])  # 3.9 N, a retraction-like pull
    data.xfrc_applied[model.body(handle.tip_body).id, :3] = force
    panda.step(int(1.5 / panda.control_period))
    measured, torque = panda.wrench()
    assert np.linalg.norm(measured - force) < 0.02 * np.linalg.norm(force)
    origin = data.site_xpos[model.site(handle.sensor_site).id]
    expected_torque = np.cross(panda.tip_pose()[0] - origin, force)
    assert np.linalg.norm(torque - expected_torque) < 0.02 * np.linalg.norm(expected_torque)
    # The sensor frame is the same wrench, rotated.
    rotation = data.site_xmat[model.site(handle.sensor_site).id].reshape(3, 3)
    f_sensor, t_sensor = panda.wrench("sensor")
    # R (Rᵀ f): two 3-term products and R orthonormal to a few roundings, of |f| < 4 N and
    # |t| < 1 N m: within ~1e-14; 1e-12 leaves room.
    np.testing.assert_allclose(rotation @ f_sensor, measured, atol=1e-12)
    np.testing.assert_allclose(rotation @ t_sensor, torque, atol=1e-12)
    # The integral action holds the tip in place against the load.
    assert np.linalg.norm(panda.tip_pose()[0] - GRASP) < 1e-5


def test_tissue_like_spring_force_is_read():
    # The tip tied (stiff connect equality, as a scene ties tissue) to a weightless anchor on
    # three slide joints with 200 N/m springs, about a latex gallbladder's pull. Pulling the
    # tip 20 mm away, the wrist reads the springs' force.
    stiffness = 200.0
    spec = mujoco.MjSpec()
    anchor = spec.worldbody.add_body(name="anchor", pos=GRASP, gravcomp=1.0)
    for axis in np.eye(3):
        anchor.add_joint(
            type=mujoco.mjtJoint.mjJNT_SLIDE, axis=axis, stiffness=stiffness, damping=5.0
        )
    anchor.add_geom(size=[0.002, 0, 0], mass=0.05, contype=0, conaffinity=0)
    spec.add_equality(
        type=mujoco.mjtEq.mjEQ_CONNECT,
        name1="panda_tip",
        name2="anchor",
        objtype=mujoco.mjtObj.mjOBJ_BODY,
        solref=[-1e7, -1e4],
    )
    # The scene's integrator and step: the stiff equality needs the implicit update.
    panda = make_panda(DISCRETE, 0.004, spec=spec)
    assert panda.handle.tip_body == "panda_tip"
    # Anchor points at both bodies' origins (set after compiling, as for a grasp).
    panda.model.eq_data[0, :6] = 0.0
    pull = np.array([0.01, 0.015, 0.01])
    panda.command(GRASP + pull)
    panda.step(int(2.0 / panda.control_period))
    force, _ = panda.wrench()
    stretch = panda.data.qpos[:3].copy()  # the anchor's slide joints come first
    np.testing.assert_allclose(stretch, pull, atol=2e-4)
    expected = -stiffness * stretch  # the springs pull the tip back
    assert np.linalg.norm(force - expected) < 0.02 * np.linalg.norm(expected)


# --- placement -------------------------------------------------------------------------------


def test_recommended_base_reaches_the_retraction_workspace_comfortably():
    handle = sp.add_panda(
        mujoco.MjSpec(), scene_panda.BASE_POSITION, sp.rotation_z(scene_panda.BASE_YAW)
    )
    q0 = handle.initial_configuration(GRASP, scene_panda.TOOL_AXIS)
    start = handle.tip_pose(q0)
    np.testing.assert_allclose(start[:3, 3], GRASP, atol=1e-6)
    axis = np.asarray(scene_panda.TOOL_AXIS) / np.linalg.norm(scene_panda.TOOL_AXIS)
    assert start[:3, 2] @ axis > np.cos(1e-3)
    world_to_base = np.linalg.inv(handle.base_transform)
    worst = pk.PANDA_LIMITS.clearance(q0).min()
    for dx in (-0.04, 0.04):
        for dy in (-0.03, 0.09):
            for dz in (-0.01, 0.07):
                goal = start.copy()
                goal[:3, 3] += (dx, dy, dz)
                result = pk.inverse_kinematics(
                    world_to_base @ goal, handle.tool.tcp(), q_seed=q0, q_rest=q0, margin=0.05
                )
                assert result.converged
                worst = min(worst, pk.PANDA_LIMITS.clearance(result.q).min())
    assert worst > 0.8


# --- inputs ----------------------------------------------------------------------------------


def test_inputs_are_checked_and_arrays_not_mutated():
    spec = mujoco.MjSpec()
    base = np.array([0.1, 0.2, 0.0])
    rot = sp.rotation_z(0.3)
    handle = sp.add_panda(spec, base, rot)
    np.testing.assert_array_equal(base, (0.1, 0.2, 0.0))
    with pytest.raises(InputError, match="base_rotation"):
        sp.add_panda(mujoco.MjSpec(), base, 2.0 * rot)
    with pytest.raises(InputError, match="spec"):
        sp.add_panda("scene.xml")
    model = spec.compile()
    data = mujoco.MjData(model)
    with pytest.raises(InputError, match="control_period"):
        sp.SimPanda(model, data, handle, sp.ControllerConfig(control_period=0.003))
    with pytest.raises(InputError, match="limit_margin"):
        sp.ControllerConfig(limit_margin=-0.1)
    panda = sp.SimPanda(model, data, handle)
    q = np.array(pk.Q_READY)
    panda.set_configuration(q)
    target = panda.tip_pose()[0] + 0.01
    kept = target.copy()
    panda.command(target)
    panda.step(5)
    np.testing.assert_array_equal(target, kept)
    np.testing.assert_array_equal(q, pk.Q_READY)
    with pytest.raises(InputError, match="position"):
        panda.command(np.zeros(2))
    with pytest.raises(InputError, match="position"):
        panda.command(np.array([np.nan, 0.0, 0.0]))
    with pytest.raises(InputError, match="rotation"):
        panda.command(target, np.ones((3, 3)))
    with pytest.raises(InputError, match="frame"):
        panda.wrench("tool")
    with pytest.raises(InputError, match="q"):
        panda.set_configuration(np.array(pk.PANDA_LIMITS.q_max))
    with pytest.raises(InputError, match="tip_position"):
        handle.initial_configuration(base + (3.0, 0.0, 0.0))


def test_explicit_integrator_with_a_long_step_is_refused():
    spec = mujoco.MjSpec()
    spec.option.timestep = 0.004
    handle = sp.add_panda(spec)
    model = spec.compile()
    with pytest.raises(InputError, match="integrator"):
        sp.SimPanda(model, mujoco.MjData(model), handle, sp.ControllerConfig(control_period=0.004))


def test_runs_are_deterministic():
    runs = []
    for _ in range(2):
        panda = make_panda()
        panda.command(GRASP + (0.01, 0.02, 0.03))
        panda.step(200)
        runs.append(panda.joint_positions())
    np.testing.assert_array_equal(runs[0], runs[1])
