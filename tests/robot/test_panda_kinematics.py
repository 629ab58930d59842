"""Numpy kinematics of the Franka Panda: FK check point, Jacobian, limits, IK (no MuJoCo)."""

from __future__ import annotations

import numpy as np
import pytest
from float_bounds import U64, gamma

from dkmp.errors import InputError
from dkmp.robot import kinematics as pk

#: A tool centre point 0.43 m along the flange's z axis (adapter plus laparoscopic shaft).
TCP = pk.translation((0.0, 0.0, 0.43))


def _frames_rounding(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bounds (..., 8, 4, 4) on how far ``pk.link_frames(q)`` in float64 can lie from the
    exact products of their factors, and those products' absolute values (first order): cos
    and sin within 2 u (libm), each 4 × 4 product within γ₄ of its absolute value, earlier
    errors carried through the absolute values of the later factors."""
    q = np.asarray(q, float)
    joint = np.zeros(q.shape + (4, 4))
    c, s = np.abs(np.cos(q)), np.abs(np.sin(q))
    joint[..., 0, 0] = joint[..., 1, 1] = c
    joint[..., 0, 1] = joint[..., 1, 0] = s
    joint[..., 2, 2] = joint[..., 3, 3] = 1.0
    joint[..., 2, 3] = np.abs(pk._D)
    joint_error = np.zeros_like(joint)
    joint_error[..., :2, :2] = 2 * U64
    fixed = np.abs(pk._FIXED)
    fixed_error = U64 * (fixed + 1.0)  # cos(±π/2) is 6e-17, not 0; the lengths are decimals
    g4 = gamma(4, U64)
    local = fixed @ joint
    local_error = fixed_error @ joint + fixed @ joint_error + g4 * local
    frames = np.empty(q.shape[:-1] + (pk.N_JOINTS + 1, 4, 4))
    errors = np.empty_like(frames)
    frames[..., 0, :, :], errors[..., 0, :, :] = local[..., 0, :, :], local_error[..., 0, :, :]
    for i in range(1, pk.N_JOINTS):
        f, e = frames[..., i - 1, :, :], errors[..., i - 1, :, :]
        a, a_error = local[..., i, :, :], local_error[..., i, :, :]
        frames[..., i, :, :] = f @ a
        errors[..., i, :, :] = e @ a + f @ a_error + g4 * (f @ a)
    # The flange: FLANGE_D along the last z axis, one product and one sum.
    last, last_error = frames[..., -2, :, :], errors[..., -2, :, :]
    frames[..., -1, :, :], errors[..., -1, :, :] = last, last_error
    errors[..., -1, :3, 3] += pk.FLANGE_D * last_error[..., :3, 2]
    errors[..., -1, :3, 3] += 2 * U64 * (last[..., :3, 3] + pk.FLANGE_D * last[..., :3, 2])
    frames[..., -1, :3, 3] += pk.FLANGE_D * last[..., :3, 2]
    return errors, frames


def _fk_rounding(q: np.ndarray, tcp: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_frames_rounding` of ``pk.forward_kinematics(q, tcp)``: the flange's, through
    the TCP's product."""
    tcp = np.abs(np.eye(4) if tcp is None else np.asarray(tcp, float))
    errors, frames = _frames_rounding(q)
    end = frames[..., -1, :, :] @ tcp
    return errors[..., -1, :, :] @ tcp + gamma(4, U64) * end, end


def _abs_cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The terms of ``a × b`` summed in absolute value (a bound on it, and on its change)."""
    return np.array(
        [a[1] * b[2] + a[2] * b[1], a[2] * b[0] + a[0] * b[2], a[0] * b[1] + a[1] * b[0]]
    )


def random_configurations(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(pk.PANDA_LIMITS.lower(0.2), pk.PANDA_LIMITS.upper(0.2), (n, 7))


def test_flange_at_the_published_check_point():
    flange = pk.forward_kinematics(pk.Q_READY)
    np.testing.assert_allclose(flange[:3, 3], (0.3069, 0.0, 0.5903), atol=1e-3)  # 4 digits
    # The flange points straight down in the ready pose: to the rounding of the chain, and of
    # the angles (multiples of π/4, each within u of its value, turning the axis by as much).
    error, _ = _fk_rounding(np.array(pk.Q_READY))
    tol = error[:3, 2] + U64 * np.abs(pk.Q_READY).sum()
    np.testing.assert_allclose(flange[:3, 2], (0.0, 0.0, -1.0), rtol=0, atol=tol.max())


def test_forward_kinematics_is_batched():
    q = random_configurations(6).reshape(2, 3, 7)
    batched = pk.forward_kinematics(q, TCP)
    assert batched.shape == (2, 3, 4, 4)
    # The same chain of products, batched or not: within twice its rounding.
    error, _ = _fk_rounding(q, TCP)
    for i in range(2):
        for j in range(3):
            single = pk.forward_kinematics(q[i, j], TCP)
            assert (np.abs(batched[i, j] - single) <= 2 * error[i, j]).all()
    assert pk.jacobian(q, TCP).shape == (2, 3, 6, 7)


def test_jacobian_matches_finite_differences():
    h = 1e-6
    # Central differences: truncation h² |p‴| / 6 with |p‴| ≤ the arm's reach (a point turning
    # about an axis at distance ≤ ρ), none for the rotation (two turns about one axis compose
    # exactly); rounding: each pose's own (_fk_rounding) over 2h, the rotation vector's
    # antisymmetric part of R₊ R₋ᵀ, and the Jacobian's own (its frames' rounding through
    # z × lever).
    reach = np.abs(pk.DH_A).sum() + np.sum(pk.DH_D) + pk.FLANGE_D + 0.43
    for q in random_configurations(5, seed=1):
        jac = pk.jacobian(q, TCP)
        numeric = np.empty((6, 7))
        tol = np.empty((6, 7))
        frame_error, frames = _frames_rounding(q)
        end_error, end = _fk_rounding(q, TCP)
        for k in range(7):
            dq = np.zeros(7)
            dq[k] = h
            plus, minus = pk.forward_kinematics(q + dq, TCP), pk.forward_kinematics(q - dq, TCP)
            numeric[:3, k] = (plus[:3, 3] - minus[:3, 3]) / (2 * h)
            numeric[3:, k] = pk.rotation_vector(plus[:3, :3] @ minus[:3, :3].T) / (2 * h)
            (e_plus, a_plus), (e_minus, a_minus) = (_fk_rounding(q + s * dq, TCP) for s in (1, -1))
            position = (e_plus[:3, 3] + e_minus[:3, 3]) / (2 * h) + h**2 * reach / 6
            r_error = e_plus[:3, :3] @ a_minus[:3, :3].T + a_plus[:3, :3] @ e_minus[:3, :3].T
            r_error += gamma(3, U64) * (a_plus[:3, :3] @ a_minus[:3, :3].T)
            rotation = (r_error + r_error.T)[[2, 0, 1], [1, 2, 0]] / (2 * h)
            z, dz = frames[k, :3, 2], frame_error[k, :3, 2]
            lever = end[:3, 3] + frames[k, :3, 3]  # absolute values: a bound on |lever|
            dlever = end_error[:3, 3] + frame_error[k, :3, 3] + U64 * lever
            cross = _abs_cross(dz, lever) + _abs_cross(z, dlever) + 2 * U64 * _abs_cross(z, lever)
            tol[:3, k] = position + 1.01 * cross
            tol[3:, k] = 1.01 * rotation + dz
        assert tol.max() < 1e-6
        np.testing.assert_array_less(np.abs(jac - numeric), tol)


def test_limits_are_franka_datasheet_values():
    # Franka's "Limits for Panda" table, restated here so that a typo in the module shows.
    lim = pk.PANDA_LIMITS
    assert lim.q_max == (2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973)
    assert lim.q_min == (-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973)
    assert lim.dq_max == (2.175,) * 4 + (2.61,) * 3
    assert lim.ddq_max == (15, 7.5, 10, 12.5, 15, 20, 20)
    assert lim.tau_max == (87,) * 4 + (12,) * 3
    with pytest.raises(AttributeError):
        lim.q_max = lim.q_min  # frozen


def test_limits_dataclass_checks_its_values():
    good = dict(
        q_min=(-1.0,) * 7, q_max=(1.0,) * 7, dq_max=(1.0,) * 7, ddq_max=(1.0,) * 7, tau_max=(1,) * 7
    )
    with pytest.raises(InputError, match="q_min"):
        pk.JointLimits(**{**good, "q_min": (2.0,) * 7})
    with pytest.raises(InputError, match="dq_max"):
        pk.JointLimits(**{**good, "dq_max": (1.0,) * 6})
    with pytest.raises(InputError, match="tau_max"):
        pk.JointLimits(**{**good, "tau_max": (0.0,) * 7})


@pytest.mark.parametrize("mode", ["full", "axis", "none"])
def test_inverse_kinematics_reaches_reachable_poses(mode):
    margin = 0.1
    for q_true in random_configurations(4, seed=2):
        target = pk.forward_kinematics(q_true, TCP)
        result = pk.inverse_kinematics(target, TCP, orientation=mode, margin=margin)
        assert result.converged
        reached = pk.forward_kinematics(result.q, TCP)
        assert np.linalg.norm(reached[:3, 3] - target[:3, 3]) < 1e-4
        if mode == "full":
            assert np.linalg.norm(pk.rotation_vector(reached[:3, :3] @ target[:3, :3].T)) < 1e-3
        if mode == "axis":
            assert reached[:3, 2] @ target[:3, 2] > np.cos(1e-3)
        # Clipped to the limits less the margin: roundings of angles ≤ 3.8 rad (~1e-15) apart.
        assert (pk.PANDA_LIMITS.clearance(result.q) >= margin - 1e-12).all()


def test_inverse_kinematics_reports_unreachable_targets():
    far = pk.translation((2.0, 0.0, 0.5))
    result = pk.inverse_kinematics(far, TCP, orientation="none", max_iter=50)
    assert not result.converged
    assert result.position_error > 0.5
    assert (pk.PANDA_LIMITS.clearance(result.q) >= 0.1 - 1e-12).all()


def test_rotation_vector_round_trip_including_half_turns():
    rng = np.random.default_rng(3)
    vectors = [rng.normal(size=3) for _ in range(5)]
    vectors += [np.array([0.0, 0.0, np.pi]), np.array([1.0, 1.0, 0.0]) / np.sqrt(2) * np.pi]
    # Angles ≤ 2 and half turns (the branch through R + I): a few roundings of numbers ≤ π
    # each way (~1e-15); 1e-9 leaves room and a wrong axis or angle is off by O(1).
    for w in vectors:
        w = w if np.linalg.norm(w) <= np.pi else w / np.linalg.norm(w) * 2.0
        back = pk.rotation_vector(pk.rotation_from_vector(w))
        np.testing.assert_allclose(
            pk.rotation_from_vector(back), pk.rotation_from_vector(w), atol=1e-9
        )


def test_inputs_are_validated_and_not_mutated():
    with pytest.raises(InputError, match="q"):
        pk.forward_kinematics(np.zeros(6))
    with pytest.raises(InputError, match="q"):
        pk.jacobian(np.full(7, np.nan))
    with pytest.raises(InputError, match="tcp"):
        pk.forward_kinematics(np.zeros(7), np.ones((4, 4)))
    with pytest.raises(InputError, match="orientation"):
        pk.inverse_kinematics(np.eye(4), orientation="roll")
    q = np.array(pk.Q_READY)
    tcp = TCP.copy()
    pk.jacobian(q, tcp)
    pk.inverse_kinematics(pk.forward_kinematics(q, tcp), tcp, q_seed=q, q_rest=q)
    np.testing.assert_array_equal(q, pk.Q_READY)
    np.testing.assert_array_equal(tcp, TCP)
