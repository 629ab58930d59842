"""Franka Emika Panda kinematics in numpy: forward kinematics, geometric Jacobian, limits, IK.

Everything here is pure numpy (no MuJoCo), so that a controller, a planner or a test can use the
arm's kinematics without a simulator. Angles in radians, lengths in metres, all poses in the
robot's base frame (``panda_link0``) unless a base transform is given.

Kinematic model
---------------
Modified Denavit-Hartenberg parameters (Craig's convention) as published by Franka in "Robot and
interface specifications" (https://frankaemika.github.io/docs/control_parameters.html, table
"Denavit-Hartenberg parameters"). Row ``i`` gives the transform from frame ``i-1`` to frame ``i``::

    T_{i-1,i} = RotX(alpha_i) TransX(a_i) RotZ(q_i) TransZ(d_i)

so joint ``i`` turns about the z axis of frame ``i``, and the flange is frame 7 moved
:data:`FLANGE_D` along its z axis. A tool centre point (TCP) is a fixed (4, 4) transform from the
flange.

Limits
------
:data:`PANDA_LIMITS` holds the joint position, velocity, acceleration and torque limits of the
Panda ("Limits for Panda", ``control-parameters-joint-panda.csv`` of Franka's documentation at
https://frankaemika.github.io/docs/control_parameters.html, checked against the stored copy of
github.com/frankaemika/docs): q_max, q_min, dq_max, ddq_max and tau_j_max exactly as tabulated.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dkmp.errors import InputError

#: Number of joints.
N_JOINTS = 7

#: Modified DH parameters of joints 1..7 (Franka's table): a_i, d_i (m) and alpha_i (rad).
DH_A = (0.0, 0.0, 0.0, 0.0825, -0.0825, 0.0, 0.088)
DH_D = (0.333, 0.0, 0.316, 0.0, 0.384, 0.0, 0.0)
DH_ALPHA = (0.0, -np.pi / 2, np.pi / 2, np.pi / 2, -np.pi / 2, np.pi / 2, np.pi / 2)
#: Offset of the flange from frame 7 along its z axis (m).
FLANGE_D = 0.107

#: Franka's "ready" pose, also the reference configuration of the published FK check.
Q_READY = (0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4)


@dataclass(frozen=True)
class JointLimits:
    """Joint limits of a 7-joint arm (one value per joint, joint 1 first).

    Attributes
    ----------
    q_min, q_max : tuple of 7 float
        Position limits (rad).
    dq_max : tuple of 7 float
        Velocity limits (rad/s).
    ddq_max : tuple of 7 float
        Acceleration limits (rad/s^2).
    tau_max : tuple of 7 float
        Torque limits (N m).
    """

    q_min: tuple[float, ...]
    q_max: tuple[float, ...]
    dq_max: tuple[float, ...]
    ddq_max: tuple[float, ...]
    tau_max: tuple[float, ...]

    def __post_init__(self) -> None:
        for name in ("q_min", "q_max", "dq_max", "ddq_max", "tau_max"):
            value = np.asarray(getattr(self, name), dtype=float)
            if value.shape != (N_JOINTS,) or not np.isfinite(value).all():
                raise InputError(f"{name}: expected {N_JOINTS} finite values, got {value!r}")
        if not (np.asarray(self.q_min) < np.asarray(self.q_max)).all():
            raise InputError("q_min, q_max: expected q_min < q_max for every joint")
        for name in ("dq_max", "ddq_max", "tau_max"):
            if not (np.asarray(getattr(self, name)) > 0).all():
                raise InputError(f"{name}: expected positive values")

    def lower(self, margin: float = 0.0) -> np.ndarray:
        """Lower position limits moved inwards by ``margin`` (rad), shape (7,)."""
        return np.asarray(self.q_min, dtype=float) + margin

    def upper(self, margin: float = 0.0) -> np.ndarray:
        """Upper position limits moved inwards by ``margin`` (rad), shape (7,)."""
        return np.asarray(self.q_max, dtype=float) - margin

    def clearance(self, q: np.ndarray) -> np.ndarray:
        """Distance (rad) of each joint of ``q`` (shape (..., 7)) to its nearer limit.

        Negative where a joint is outside its range. Returns shape (..., 7).
        """
        q = _joints(q, "q")
        return np.minimum(q - self.lower(), self.upper() - q)


#: The Panda's limits from Franka's documentation (see the module docstring).
PANDA_LIMITS = JointLimits(
    q_min=(-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973),
    q_max=(2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973),
    dq_max=(2.1750, 2.1750, 2.1750, 2.1750, 2.6100, 2.6100, 2.6100),
    ddq_max=(15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0),
    tau_max=(87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0),
)


# --- helpers ---------------------------------------------------------------------------------

_EYE3 = np.eye(3)
_EYE3.setflags(write=False)


def _joints(q: np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(q, dtype=float)
    if a.ndim < 1 or a.shape[-1] != N_JOINTS or not np.isfinite(a).all():
        raise InputError(f"{name}: expected finite joint angles of shape (..., 7), got {a.shape}")
    return a


def _transform(t: np.ndarray | None, name: str) -> np.ndarray:
    if t is None:
        return np.eye(4)
    a = np.asarray(t, dtype=float)
    if a.shape != (4, 4) or not np.isfinite(a).all():
        raise InputError(f"{name}: expected a finite (4, 4) homogeneous transform, got {a.shape}")
    check_rotation(a[:3, :3], name)
    if np.abs(a[3] - (0.0, 0.0, 0.0, 1.0)).max() > 1e-12:
        raise InputError(f"{name}: expected last row (0, 0, 0, 1), got {a[3]}")
    return a


def check_rotation(r: np.ndarray, name: str, tol: float = 1e-6) -> np.ndarray:
    """Return ``r`` as a float (3, 3) array if it is a proper rotation, else raise InputError."""
    a = np.asarray(r, dtype=float)
    if a.shape != (3, 3) or not np.isfinite(a).all():
        raise InputError(f"{name}: expected a finite (3, 3) rotation matrix, got shape {a.shape}")
    # Plain max-abs tests (np.allclose costs more than a whole Jacobian on a 3 x 3).
    if np.abs(a @ a.T - _EYE3).max() > tol or np.linalg.det(a) < 0:
        raise InputError(f"{name}: expected an orthonormal rotation matrix with det +1")
    return a


def translation(p: np.ndarray) -> np.ndarray:
    """Homogeneous transform (4, 4) of a pure translation ``p`` (3,)."""
    t = np.eye(4)
    t[:3, 3] = p
    return t


def homogeneous(rotation: np.ndarray, position: np.ndarray) -> np.ndarray:
    """Homogeneous transform (4, 4) from a rotation (3, 3) and a position (3,)."""
    t = np.eye(4)
    t[:3, :3] = rotation
    t[:3, 3] = position
    return t


def rotation_vector(r: np.ndarray) -> np.ndarray:
    """Axis times angle (3,) of the rotation matrix ``r`` (3, 3); angle in [0, pi]."""
    cos = np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(cos)
    w = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    if angle < 1e-9:
        return 0.5 * w
    if np.pi - angle < 1e-6:
        # Near a half turn the antisymmetric part vanishes: take the axis from r + I.
        k = int(np.argmax(np.diag(r)))
        axis = (r[:, k] + np.eye(3)[:, k]) / np.sqrt(2.0 * (1.0 + r[k, k]))
        return axis * angle
    return w * (angle / (2.0 * np.sin(angle)))


def rotation_from_vector(w: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of the rotation vector ``w`` (3,) (Rodrigues' formula)."""
    angle = float(np.linalg.norm(w))
    if angle < 1e-12:
        return np.eye(3)
    k = np.asarray(w, dtype=float) / angle
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * kx + (1.0 - np.cos(angle)) * (kx @ kx)


def pose_error(current: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Twist-like error (6,) that moves ``current`` to ``target`` (both (4, 4), same frame).

    Position difference first, then the rotation vector of ``R_target R_current^T`` (both in the
    common frame), matching the row order of :func:`jacobian`.
    """
    e = np.empty(6)
    e[:3] = target[:3, 3] - current[:3, 3]
    e[3:] = rotation_vector(target[:3, :3] @ current[:3, :3].T)
    return e


# --- forward kinematics ----------------------------------------------------------------------

# The constant part RotX(alpha_i) TransX(a_i) of each joint's transform, shape (7, 4, 4).
_FIXED = np.zeros((N_JOINTS, 4, 4))
for _i, (_a, _alpha) in enumerate(zip(DH_A, DH_ALPHA)):
    _c, _s = np.cos(_alpha), np.sin(_alpha)
    _FIXED[_i] = [[1, 0, 0, _a], [0, _c, -_s, 0], [0, _s, _c, 0], [0, 0, 0, 1]]
_FIXED.setflags(write=False)
_D = np.asarray(DH_D)


def link_frames(q: np.ndarray) -> np.ndarray:
    """Frames 1..7 and the flange in the base frame.

    Parameters
    ----------
    q : array_like, shape (..., 7)
        Joint angles (rad).

    Returns
    -------
    ndarray, shape (..., 8, 4, 4)
        ``[..., i]`` is frame ``i + 1`` (joint ``i + 1`` turns about its z axis through its
        origin); ``[..., 7]`` is the flange.
    """
    q = _joints(q, "q")
    c, s = np.cos(q), np.sin(q)
    # RotZ(q_i) TransZ(d_i) for every joint, shape (..., 7, 4, 4).
    joint = np.zeros(q.shape + (4, 4))
    joint[..., 0, 0] = c
    joint[..., 0, 1] = -s
    joint[..., 1, 0] = s
    joint[..., 1, 1] = c
    joint[..., 2, 2] = 1.0
    joint[..., 2, 3] = _D
    joint[..., 3, 3] = 1.0
    local = _FIXED @ joint
    frames = np.empty(q.shape[:-1] + (N_JOINTS + 1, 4, 4))
    frames[..., 0, :, :] = local[..., 0, :, :]
    for i in range(1, N_JOINTS):
        frames[..., i, :, :] = frames[..., i - 1, :, :] @ local[..., i, :, :]
    frames[..., N_JOINTS, :, :] = frames[..., N_JOINTS - 1, :, :]
    # Flange: TransZ(FLANGE_D) from frame 7 (no rotation).
    frames[..., N_JOINTS, :3, 3] += FLANGE_D * frames[..., N_JOINTS - 1, :3, 2]
    return frames


def forward_kinematics(q: np.ndarray, tcp: np.ndarray | None = None) -> np.ndarray:
    """Pose of the flange (or of a tool centre point) in the base frame.

    Parameters
    ----------
    q : array_like, shape (..., 7)
        Joint angles (rad).
    tcp : array_like, shape (4, 4), optional
        Transform from the flange to the tool centre point; the flange itself if omitted.

    Returns
    -------
    ndarray, shape (..., 4, 4)
    """
    t = _transform(tcp, "tcp")
    return link_frames(q)[..., N_JOINTS, :, :] @ t


def jacobian(q: np.ndarray, tcp: np.ndarray | None = None) -> np.ndarray:
    """Geometric Jacobian of the flange or TCP in the base frame.

    Parameters
    ----------
    q : array_like, shape (..., 7)
        Joint angles (rad).
    tcp : array_like, shape (4, 4), optional
        Transform from the flange to the tool centre point.

    Returns
    -------
    ndarray, shape (..., 6, 7)
        Rows 0-2 map joint velocities to the linear velocity of the TCP point, rows 3-5 to the
        angular velocity, both in the base frame.
    """
    return pose_and_jacobian(q, tcp)[1]


def pose_and_jacobian(
    q: np.ndarray, tcp: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """TCP pose and geometric Jacobian together (one pass over the chain).

    Parameters
    ----------
    q : array_like, shape (..., 7)
        Joint angles (rad).
    tcp : array_like, shape (4, 4), optional
        Transform from the flange to the tool centre point.

    Returns
    -------
    pose : ndarray, shape (..., 4, 4)
        As :func:`forward_kinematics`.
    jac : ndarray, shape (..., 6, 7)
        As :func:`jacobian`.
    """
    t = _transform(tcp, "tcp")
    frames = link_frames(q)
    end = frames[..., N_JOINTS, :, :] @ t
    z = frames[..., :N_JOINTS, :3, 2]  # (..., 7, 3) joint axes
    lever = end[..., None, :3, 3] - frames[..., :N_JOINTS, :3, 3]  # from points on the axes
    jac = np.empty(z.shape[:-2] + (6, N_JOINTS))
    # z x lever, written out (np.cross spends most of its time on axis bookkeeping).
    jac[..., 0, :] = z[..., 1] * lever[..., 2] - z[..., 2] * lever[..., 1]
    jac[..., 1, :] = z[..., 2] * lever[..., 0] - z[..., 0] * lever[..., 2]
    jac[..., 2, :] = z[..., 0] * lever[..., 1] - z[..., 1] * lever[..., 0]
    jac[..., 3:, :] = np.swapaxes(z, -1, -2)
    return end, jac


# --- inverse kinematics ----------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class IKResult:
    """Result of :func:`inverse_kinematics`.

    Attributes
    ----------
    q : ndarray, shape (7,)
        Joint angles (rad), inside the limits shrunk by the margin.
    position_error : float
        Remaining TCP position error (m).
    orientation_error : float
        Remaining TCP orientation error (rad); 0 when no orientation was asked for.
    converged : bool
        Both errors below the tolerances.
    """

    q: np.ndarray
    position_error: float
    orientation_error: float
    converged: bool


#: Deterministic extra seeds for :func:`inverse_kinematics` (rad): the ready pose with the base
#: joint turned, elbow and wrist variations, so that poses far from the ready pose converge too.
_IK_SEEDS = (
    Q_READY,
    (0.6, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8),
    (-0.6, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8),
    (0.0, 0.3, 0.0, -1.8, 0.0, 2.2, 0.8),
    (1.2, 0.0, 0.0, -2.0, 0.0, 2.0, 0.8),
    (-1.2, 0.0, 0.0, -2.0, 0.0, 2.0, 0.8),
    (0.0, 0.5, 0.0, -1.2, 0.0, 1.8, 0.8),
    (0.0, -0.6, 0.0, -2.6, 0.0, 2.6, 0.8),
)


def inverse_kinematics(
    target: np.ndarray,
    tcp: np.ndarray | None = None,
    *,
    orientation: str = "full",
    q_seed: np.ndarray | None = None,
    q_rest: np.ndarray | None = None,
    limits: JointLimits = PANDA_LIMITS,
    margin: float = 0.1,
    position_tol: float = 1e-5,
    orientation_tol: float = 1e-4,
    max_iter: int = 300,
) -> IKResult:
    """Joint angles that put the TCP at ``target``, preferring a configuration near ``q_rest``.

    Damped least squares (Levenberg-Marquardt) from several deterministic seeds, joints clamped
    to the limits shrunk by ``margin``; the redundant degrees of freedom are pulled towards
    ``q_rest`` in the task's null space. Of the converged solutions the most comfortable wins:
    the largest distance of its nearest joint to a limit, less 0.01 times its distance to
    ``q_rest`` (rad), so a start well away from the limits.

    Parameters
    ----------
    target : array_like, shape (4, 4)
        TCP pose in the base frame.
    tcp : array_like, shape (4, 4), optional
        Flange to TCP transform.
    orientation : {"full", "axis", "none"}
        Match the whole orientation, only the direction of the TCP's z axis (the roll about it
        is free, e.g. for a coaxial tool), or only the position.
    q_seed : array_like, shape (7,), optional
        First seed to try (e.g. the current configuration).
    q_rest : array_like, shape (7,), optional
        Preferred configuration (default: :data:`Q_READY`).
    limits : JointLimits
    margin : float
        Keep every joint this far (rad) inside its limits.
    position_tol, orientation_tol : float
        Convergence tolerances (m, rad).
    max_iter : int
        Iterations per seed.

    Returns
    -------
    IKResult
        The best converged solution, or the least-error one if none converged.
    """
    goal = _transform(target, "target")
    tcp_t = _transform(tcp, "tcp")
    if orientation not in ("full", "axis", "none"):
        raise InputError(f"orientation: expected 'full', 'axis' or 'none', got {orientation!r}")
    if not 0.0 <= margin < 0.5:
        raise InputError(f"margin: expected a value in [0, 0.5) rad, got {margin}")
    if not (isinstance(max_iter, int) and max_iter > 0):
        raise InputError(f"max_iter: expected a positive integer, got {max_iter!r}")
    lo, hi = limits.lower(margin), limits.upper(margin)
    rest_q = Q_READY if q_rest is None else _joints(q_rest, "q_rest").reshape(N_JOINTS)
    rest = np.clip(np.asarray(rest_q, dtype=float), lo, hi)
    seeds = [np.asarray(s, dtype=float) for s in _IK_SEEDS]
    if q_seed is not None:
        seeds.insert(0, _joints(q_seed, "q_seed").reshape(N_JOINTS).copy())

    def residual(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Task error and Jacobian for the chosen orientation mode."""
        pose, jac = pose_and_jacobian(q, tcp_t)
        if orientation == "full":
            return pose_error(pose, goal), jac
        if orientation == "none":
            return goal[:3, 3] - pose[:3, 3], jac[:3]
        # Axis only: the error turns the TCP's z axis onto the goal's; the rows of the angular
        # Jacobian along the axis (the roll) are removed from the task.
        z, z_goal = pose[:3, 2], goal[:3, 2]
        proj = np.eye(3) - np.outer(z, z)
        err = np.concatenate([goal[:3, 3] - pose[:3, 3], np.cross(z, z_goal)])
        return err, np.vstack([jac[:3], proj @ jac[3:]])

    candidates: list[tuple[tuple[float, float], IKResult]] = []
    for seed in seeds:
        q = np.clip(seed, lo, hi)
        for _ in range(max_iter):
            err, jac = residual(q)
            if np.linalg.norm(err[:3]) < position_tol and np.linalg.norm(err[3:]) < orientation_tol:
                break
            step = _dls_step(jac, err, damping=1e-3)
            # Null-space pull towards the rest posture (weak, so it never fights the task).
            pinv = np.linalg.pinv(jac, rcond=1e-8)
            step += (np.eye(N_JOINTS) - pinv @ jac) @ (0.2 * (rest - q))
            # Limit the step so that the linearisation stays valid far from the goal.
            norm = np.linalg.norm(step)
            if norm > 0.3:
                step *= 0.3 / norm
            q = np.clip(q + step, lo, hi)
        pose = forward_kinematics(q, tcp_t)
        pos_err = float(np.linalg.norm(goal[:3, 3] - pose[:3, 3]))
        rot_err = 0.0
        if orientation == "full":
            rot_err = float(np.linalg.norm(rotation_vector(goal[:3, :3] @ pose[:3, :3].T)))
        elif orientation == "axis":
            # The angle itself, not the cross product (which also vanishes when anti-parallel).
            rot_err = float(np.arccos(np.clip(pose[:3, 2] @ goal[:3, 2], -1.0, 1.0)))
        ok = pos_err < 10 * position_tol and rot_err < 10 * orientation_tol
        clearance = float(np.min(limits.clearance(q)))
        # Converged solutions first, by comfort; then the others, by error.
        key = (
            (1.0, clearance - 0.01 * float(np.linalg.norm(q - rest)))
            if ok
            else (0.0, -(pos_err + rot_err))
        )
        candidates.append(
            (key, IKResult(q=q, position_error=pos_err, orientation_error=rot_err, converged=ok))
        )
    return max(candidates, key=lambda c: c[0])[1]


def _dls_step(jac: np.ndarray, err: np.ndarray, damping: float) -> np.ndarray:
    """Damped least-squares solution of ``jac @ dq = err`` (``J^T (J J^T + d^2 I)^-1 err``)."""
    jjt = jac @ jac.T
    jjt[np.diag_indices_from(jjt)] += damping**2
    return jac.T @ np.linalg.solve(jjt, err)
