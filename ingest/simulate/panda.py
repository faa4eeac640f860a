"""Franka Emika Panda kinematics and a light dynamics model, vectorised over time.

Kinematics: the public modified Denavit–Hartenberg parameters (Franka's documentation).
Masses and centres of mass: the identified values shipped with franka_ros' URDF
(Gaz et al., RA-L 2019), good enough for plausible gravity torques.
"""

from __future__ import annotations

import numpy as np

# Modified DH (Craig): a_{i-1}, d_i, alpha_{i-1} per joint, then the flange.
DH_A = np.array([0.0, 0.0, 0.0, 0.0825, -0.0825, 0.0, 0.088, 0.0])
DH_D = np.array([0.333, 0.0, 0.316, 0.0, 0.384, 0.0, 0.0, 0.107])
DH_ALPHA = np.array([0.0, -np.pi / 2, np.pi / 2, np.pi / 2, -np.pi / 2, np.pi / 2, np.pi / 2, 0.0])

Q_MIN = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
Q_MAX = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
Q_READY = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])

LINK_MASS = np.array([4.970684, 0.646926, 3.228604, 3.587895, 1.225946, 1.666555, 0.735522])
LINK_COM = np.array(
    [  # in each link's own frame, metres
        [3.875e-03, 2.081e-03, -4.762e-02],
        [-3.141e-03, -2.872e-02, 3.495e-03],
        [2.7518e-02, 3.9252e-02, -6.6502e-02],
        [-5.317e-02, 1.04419e-01, 2.7454e-02],
        [-1.1953e-02, 4.1065e-02, -3.8437e-02],
        [6.0149e-02, -1.4117e-02, -1.0517e-02],
        [1.0517e-02, -4.252e-03, 6.1597e-02],
    ]
)
# Reflected rotor inertia per joint (kg m^2); dominates the distal joints.
ROTOR_INERTIA = np.array([0.30, 0.30, 0.25, 0.25, 0.08, 0.06, 0.03])
# Torque sensor ranges (Nm): 87 Nm on joints 1-4, 12 Nm on joints 5-7; 13-bit sensors.
TORQUE_RANGE = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])
TORQUE_STEP = 2 * TORQUE_RANGE / 2**13
GRAVITY = np.array([0.0, 0.0, -9.81])


def frame_columns(q: np.ndarray) -> np.ndarray:
    """(4, 8, 3, n): the x, y, z axes and origin of link frames 1-7 and the flange, time last.

    Each modified-DH step ``Rx(α) Tx(a) Rz(θ) Tz(d)`` is applied to the previous frame's
    columns directly (two plane rotations and a translation), on contiguous (3, n) rows:
    cheap enough to run at every sample of a 1 kHz log.
    """
    q = np.atleast_2d(q)
    n = q.shape[0]
    theta = np.concatenate([q, np.zeros((n, 1))], axis=1).T
    ct, st = np.cos(theta), np.sin(theta)
    out = np.empty((4, 8, 3, n))
    x, y, z = np.eye(3)[:, :, None].repeat(n, axis=2)  # the base frame's axes, (3, n) each
    p = np.zeros((3, n))
    for i in range(8):
        ca, sa = np.cos(DH_ALPHA[i]), np.sin(DH_ALPHA[i])
        p = p + DH_A[i] * x
        y, z = ca * y + sa * z, ca * z - sa * y  # Rx(α)
        p = p + DH_D[i] * z
        x, y = ct[i] * x + st[i] * y, ct[i] * y - st[i] * x  # Rz(θ)
        out[0, i], out[1, i], out[2, i], out[3, i] = x, y, z, p
    return out


def forward_kinematics(q: np.ndarray) -> np.ndarray:
    """(n, 8, 4, 4) poses of link frames 1-7 and the flange in the base frame."""
    cols = frame_columns(q)
    frames = np.zeros((cols.shape[-1], 8, 4, 4))
    frames[:, :, :3, :] = cols.transpose(3, 1, 2, 0)
    frames[:, :, 3, 3] = 1.0
    return frames


def flange_pose(cols: np.ndarray) -> np.ndarray:
    """(n, 16) column-major flange pose (libfranka's ``O_T_EE``) from ``frame_columns``."""
    pose = np.zeros((cols.shape[-1], 16))
    for k in range(4):
        pose[:, 4 * k : 4 * k + 3] = cols[k, 7].T
    pose[:, 15] = 1.0
    return pose


def point_jacobian(frames: np.ndarray, link: int, point: np.ndarray) -> np.ndarray:
    """(n, 3, 7) linear Jacobian of a point fixed in ``link`` (1-7, its own frame).

    Columns of joints beyond the link are zero: a force there moves only joints 1..link.
    """
    R, p_link = frames[:, link - 1, :3, :3], frames[:, link - 1, :3, 3]
    p = p_link + R @ point
    J = np.zeros((frames.shape[0], 3, 7))
    for i in range(link):
        z, origin = frames[:, i, :3, 2], frames[:, i, :3, 3]
        J[:, :, i] = np.cross(z, p - origin)
    return J


def gravity_torque(
    cols: np.ndarray,
    mass_scale: float = 1.0,
    payload_kg: float = 0.0,
    payload_at: np.ndarray | None = None,
) -> np.ndarray:
    """(n, 7) torque the motors must supply to hold the arm (and a payload) against gravity.

    ``cols`` from ``frame_columns``. Joint i carries every mass beyond it:
    τ_i = -z_i · ((Σ m_k p_k - o_i Σ m_k) × g) over links k ≥ i, one cross product per joint.
    """
    x, y, z, origin = cols
    masses = [*(LINK_MASS * mass_scale), payload_kg]
    points = [*LINK_COM, np.zeros(3) if payload_at is None else payload_at]
    owners = [*range(7), 6]  # the payload rides on link 7
    moment = np.zeros(origin.shape[1:])  # Σ m_k p_k over the links beyond joint i, (3, n)
    total = 0.0
    tau = np.empty((origin.shape[-1], 7))
    for i in range(6, -1, -1):
        for k in (k for k, link in enumerate(owners) if link == i and masses[k]):
            px, py, pz = points[k]
            moment += masses[k] * (origin[i] + px * x[i] + py * y[i] + pz * z[i])
            total += masses[k]
        r = moment - total * origin[i]
        # z · (r × g) with g = (0, 0, -g0): -g0 (z_x r_y - z_y r_x)
        tau[:, i] = -GRAVITY[2] * (z[i, 0] * r[1] - z[i, 1] * r[0])
    return tau


def joint_inertia(q: np.ndarray) -> np.ndarray:
    """(7,) diagonal of the joint-space inertia at configuration ``q`` (point-mass links)."""
    frames = forward_kinematics(q[None])
    diag = ROTOR_INERTIA.copy()
    for k in range(1, 8):
        J = point_jacobian(frames, k, LINK_COM[k - 1])[0]
        diag += LINK_MASS[k - 1] * np.sum(J * J, axis=0)
    return diag


def quantize_torque(tau: np.ndarray) -> np.ndarray:
    """Round to the torque sensors' 13-bit resolution and clip to their range."""
    quantized: np.ndarray = np.clip(
        np.round(tau / TORQUE_STEP) * TORQUE_STEP, -TORQUE_RANGE, TORQUE_RANGE
    )
    return quantized
