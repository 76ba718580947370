"""The bending angle of the paper's Eq. 3, for arrays of quaternions (x, y, z, w, scalar last).

:func:`pneumarc.sim.plant.bending_angle_deg` is the virtual rig's own scalar copy: the simulator
does not depend on the host's package.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from pneumarc.mocap.frames import BodyKey, MocapSeries


def normalise(q: ArrayLike) -> np.ndarray:
    """``q`` (..., 4) scaled to unit length; NaN where its norm is zero or not finite."""
    q = np.asarray(q, dtype=float)
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    bad = ~np.isfinite(norm) | (norm == 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(bad, np.nan, q / np.where(bad, 1.0, norm))


def conjugate(q: ArrayLike) -> np.ndarray:
    """x, y, z, w -> -x, -y, -z, w: the inverse of a unit quaternion."""
    q = np.asarray(q, dtype=float)
    return q * np.array([-1.0, -1.0, -1.0, 1.0])


def multiply(a: ArrayLike, b: ArrayLike) -> np.ndarray:
    """The Hamilton product a (x) b of quaternions x, y, z, w (broadcasting over leading axes)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def bending_angle_deg(q1_xyzw: ArrayLike, q3_xyzw: ArrayLike) -> np.ndarray:
    """Eq. 3 for quaternions (..., 4), x, y, z, w, broadcast against each other: degrees.

    With q1 and q3 the orientations of the reference rigid body (1, the fixed top) and the end
    effector (3)::

        q_rel = q1^-1 (x) q3,    theta = (180 / pi) * 2 * acos(|q_rel,w|)

    the angle of the rotation from body 1 to body 3, in [0, 180] degrees; q and -q give the same
    angle. The inputs are normalised first; a zero or non-finite quaternion gives NaN. ``theta``
    is evaluated as ``2 * atan2(|q_rel,xyz|, |q_rel,w|)``, the same angle for a unit q_rel, which
    keeps its precision for small angles, where acos is flat."""
    rel = multiply(conjugate(normalise(q1_xyzw)), normalise(q3_xyzw))
    vec = np.linalg.norm(rel[..., :3], axis=-1)
    return np.degrees(2.0 * np.arctan2(vec, np.abs(rel[..., 3])))


def series_bending_angle_deg(series: MocapSeries, reference: BodyKey = 1, tip: BodyKey = 3) -> np.ndarray:
    """Eq. 3 for every frame of ``series`` between the bodies ``reference`` and ``tip`` (ids or
    names); NaN in frames where either is not tracked."""
    a, b = series.index(reference), series.index(tip)
    theta = bending_angle_deg(series.orientation_xyzw[:, a], series.orientation_xyzw[:, b])
    ok = series.tracked[:, a] & series.tracked[:, b]
    return np.where(ok, theta, np.nan)
