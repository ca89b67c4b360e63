"""Constant-velocity Kalman prediction and update of track states (the tracker's maths).

State x = [n, e, d, vn, ve, vd] in local NED (over ground), covariance P (6x6). Prediction with
white-acceleration process noise of spectral density q (m^2/s^3) per axis:
    F = [[I, dt I], [0, I]],  Q = q [[dt^3/3 I, dt^2/2 I], [dt^2/2 I, dt I]].
The update is linear, z = H x + noise(R). Compiled (companion.jit): the prediction of K states
(_predict_kernel) and the inverse of a symmetric 3x3 matrix (_inv_sym3_kernel), which the
tracker's kernels call.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from companion.jit import kernel

F64 = NDArray[np.float64]
_H = np.hstack([np.eye(3), np.zeros((3, 3))])


@kernel(
    "void(float64[:, :], float64[:, :, :], int64[:], float64[:], float64, float64[:, :], "
    "float64[:, :, :])"
)
def _predict_kernel(
    X: F64, P: F64, rows: NDArray[np.int64], dt_s: F64, q: float, Xp: F64, Pp: F64
) -> None:
    """Constant-velocity prediction of K states, the rows ``rows`` (K,) of X (T, 6) [p, v] NED
    (m, m/s) and P (T, 6, 6), over dt_s (K,) into Xp (K, 6), Pp (K, 6, 6) (row k: state
    rows[k]; the callers' stacked rows read in place, with no copy and no row view per state,
    each of which costs a compiled kernel two atomic reference counts). With P = [[A, B], [C,
    D]] (3x3 blocks) and F = [[I, dt I], [0, I]], F P F^T = [[A + dt (B + C) + dt^2 D, B + dt
    D], [C + dt D, D]]; plus q Q (module docstring) with |dt| (a negative dt predicts
    backwards)."""
    for k in range(rows.shape[0]):
        r = rows[k]
        dt = dt_s[k]
        a = abs(dt)
        c_vv = q * a  # q |dt|, q dt^2 / 2, q |dt|^3 / 3
        c_pv = c_vv * a * 0.5
        c_pp = c_pv * a * (2.0 / 3.0)
        for i in range(3):
            Xp[k, i] = X[r, i] + dt * X[r, i + 3]
            Xp[k, i + 3] = X[r, i + 3]
            for j in range(3):
                b = P[r, i, j + 3] + dt * P[r, i + 3, j + 3]
                c = P[r, i + 3, j] + dt * P[r, i + 3, j + 3]
                Pp[k, i, j + 3] = b
                Pp[k, i + 3, j] = c
                Pp[k, i + 3, j + 3] = P[r, i + 3, j + 3]
                Pp[k, i, j] = (
                    P[r, i, j]
                    + dt * (P[r, i, j + 3] + P[r, i + 3, j])
                    + dt * dt * (P[r, i + 3, j + 3])
                )
            Pp[k, i, i] += c_pp
            Pp[k, i, i + 3] += c_pv
            Pp[k, i + 3, i] += c_pv
            Pp[k, i + 3, i + 3] += c_vv


def predict(x: F64, P: F64, dt_s: float, q: float) -> tuple[F64, F64]:
    """Constant-velocity prediction over dt_s (negative dt predicts backwards, Q uses |dt|)."""
    Xp, Pp = predict_many(
        x.reshape(1, 6), P.reshape(1, 6, 6), np.array([dt_s], dtype=np.float64), q
    )
    return Xp[0], Pp[0]


def predict_many(X: F64, P: F64, dt_s: F64, q: float) -> tuple[F64, F64]:
    """:func:`predict` for K tracks at once: X (K, 6), P (K, 6, 6), dt_s (K,)."""
    k = X.shape[0]
    Xp = np.empty((k, 6))
    Pp = np.empty((k, 6, 6))
    _predict_kernel(
        np.asarray(X, dtype=np.float64), np.asarray(P, dtype=np.float64),
        np.arange(k, dtype=np.int64), np.asarray(dt_s, dtype=np.float64), float(q), Xp, Pp,
    )  # fmt: skip
    return Xp, Pp


@kernel("float64(float64[:, :], float64[:, :])")
def _inv_sym3_kernel(S: F64, out: F64) -> float:
    """The inverse of a symmetric 3x3 matrix S into ``out`` by cofactors (its determinant
    returned): c00 = s11 s22 - s12^2, c01 = s02 s12 - s01 s22, ... (S's upper triangle)."""
    s00, s01, s02 = S[0, 0], S[0, 1], S[0, 2]
    s11, s12, s22 = S[1, 1], S[1, 2], S[2, 2]
    c00 = s11 * s22 - s12 * s12
    c01 = s02 * s12 - s01 * s22
    c02 = s01 * s12 - s02 * s11
    c11 = s00 * s22 - s02 * s02
    c12 = s01 * s02 - s00 * s12
    c22 = s00 * s11 - s01 * s01
    det = s00 * c00 + s01 * c01 + s02 * c02
    inv = 1.0 / det
    out[0, 0] = c00 * inv
    out[0, 1] = out[1, 0] = c01 * inv
    out[0, 2] = out[2, 0] = c02 * inv
    out[1, 1] = c11 * inv
    out[1, 2] = out[2, 1] = c12 * inv
    out[2, 2] = c22 * inv
    return float(det)


def inv_sym3(S: F64) -> F64:
    """Inverses of a stack of symmetric 3x3 matrices (K, 3, 3) by cofactors (their upper
    triangles)."""
    Sf = np.asarray(S, dtype=np.float64).reshape(-1, 3, 3)
    out = np.empty_like(Sf)
    for k in range(Sf.shape[0]):
        _inv_sym3_kernel(Sf[k], out[k])
    return out


def update(x: F64, P: F64, z: F64, R: F64, H: F64 = _H) -> tuple[F64, F64]:
    """Kalman update with a linear measurement z = H x + noise(R) (Joseph form, so P stays
    symmetric positive semi-definite)."""
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    x_new = x + K @ (z - H @ x)
    IKH = np.eye(6) - K @ H
    P_new = IKH @ P @ IKH.T + K @ R @ K.T
    return x_new, 0.5 * (P_new + P_new.T)
