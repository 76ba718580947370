"""pneumarc.mocap.angle: the paper's Eq. 3 against computations written here.

Two independent references: quaternions built from a known axis and angle (the angle is then
the answer), and rotation matrices (theta = the angle of R1^T R3, from its trace, which for
rotations is 1 + 2 cos(theta)).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from pneumarc.mocap.angle import bending_angle_deg, multiply, series_bending_angle_deg
from pneumarc.mocap.frames import MocapSeries


def axis_angle(axis: tuple[float, float, float], degrees: float) -> np.ndarray:
    """The unit quaternion x, y, z, w of a rotation by ``degrees`` about ``axis``."""
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    half = math.radians(degrees) / 2
    return np.array([*(a * math.sin(half)), math.cos(half)])


def matrix(q: np.ndarray) -> np.ndarray:
    """The rotation matrix of the unit quaternion x, y, z, w (the usual Hamilton convention)."""
    x, y, z, w = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def angle_between_by_matrices(q1: np.ndarray, q3: np.ndarray) -> float:
    r = matrix(q1).T @ matrix(q3)
    return math.degrees(math.acos(np.clip((np.trace(r) - 1) / 2, -1.0, 1.0)))


@pytest.mark.parametrize(
    ("q1", "q3", "theta"),
    [
        (axis_angle((1, 0, 0), 0), axis_angle((1, 0, 0), 0), 0.0),
        (axis_angle((1, 0, 0), 0), axis_angle((1, 0, 0), 90), 90.0),
        (axis_angle((1, 0, 0), 0), axis_angle((0, 1, 1), 135), 135.0),
        (axis_angle((1, 0, 0), 0), axis_angle((0, 0, 1), 180), 180.0),
        (axis_angle((0, 1, 0), 30), axis_angle((0, 1, 0), 70), 40.0),  # same axis: the angles subtract
        (axis_angle((0, 1, 0), 30), axis_angle((0, 1, 0), 30), 0.0),  # both turned alike: not bent
        (axis_angle((1, 0, 0), 0), -axis_angle((1, 0, 0), 25), 25.0),  # -q is the same rotation
        (axis_angle((1, 0, 0), 0), axis_angle((1, 1, 0), 270), 90.0),  # 270 one way is 90 the other
        (axis_angle((1, 0, 0), 0), axis_angle((0.3, -0.2, 0.9), 0.001), 0.001),  # small: no acos cliff
        (axis_angle((1, 0, 0), 0), 3.0 * axis_angle((0, 0, 1), 60), 60.0),  # not unit: normalised first
    ],
)
def test_known_rotations(q1: np.ndarray, q3: np.ndarray, theta: float) -> None:
    assert bending_angle_deg(q1, q3) == pytest.approx(theta, abs=1e-9)


def test_the_relative_rotation_of_a_composed_pair() -> None:
    q1 = axis_angle((0.2, 1, -0.3), 33)
    q3 = multiply(q1, axis_angle((1, 0, 0.5), 47))  # body 3 = body 1 turned a further 47 degrees
    assert bending_angle_deg(q1, q3) == pytest.approx(47.0, abs=1e-9)


def test_random_pairs_against_rotation_matrices() -> None:
    rng = np.random.default_rng(20240301)
    q1 = rng.normal(size=(500, 4))
    q3 = rng.normal(size=(500, 4)) * rng.uniform(0.1, 5.0, size=(500, 1))  # any length
    want = [angle_between_by_matrices(a, b) for a, b in zip(q1, q3, strict=True)]
    np.testing.assert_allclose(bending_angle_deg(q1, q3), want, atol=1e-6)


def test_broadcasting_one_reference_against_many() -> None:
    angles = np.array([0.0, 10.0, 20.0, 170.0])
    q3 = np.stack([axis_angle((0, 0, 1), a) for a in angles])
    np.testing.assert_allclose(bending_angle_deg(axis_angle((1, 0, 0), 0), q3), angles, atol=1e-9)
    assert bending_angle_deg(q3[:, None], q3[None, :]).shape == (4, 4)


def test_a_zero_or_nan_quaternion_gives_nan() -> None:
    ident = axis_angle((1, 0, 0), 0)
    got = bending_angle_deg([ident, ident, ident], [[0, 0, 0, 0], [np.nan, 0, 0, 1], ident])
    assert np.isnan(got[0]) and np.isnan(got[1]) and got[2] == 0.0


def test_the_sims_scalar_copy_agrees() -> None:
    from pneumarc.sim.plant import bending_angle_deg as sim_angle

    rng = np.random.default_rng(7)
    for _ in range(50):
        q1, q3 = (q / np.linalg.norm(q) for q in rng.normal(size=(2, 4)))
        assert bending_angle_deg(q1, q3) == pytest.approx(sim_angle(q1, q3), abs=1e-6)


def test_a_series_is_nan_where_either_body_is_untracked() -> None:
    q = np.stack(
        [
            [axis_angle((1, 0, 0), 0), axis_angle((0, 0, 1), 5), axis_angle((0, 1, 0), 10)],
            [axis_angle((1, 0, 0), 0), axis_angle((0, 0, 1), 15), axis_angle((0, 1, 0), 20)],
            [axis_angle((1, 0, 0), 0), axis_angle((0, 0, 1), 25), axis_angle((0, 1, 0), 30)],
        ]
    )
    tracked = np.array([[True, True, True], [False, True, True], [True, True, False]])
    series = MocapSeries(
        np.array([0.0, 0.01, 0.02]), (1, 2, 3), ("RB 1", "RB 2", "RB 3"), np.zeros((3, 3, 3)), q, tracked
    )
    theta = series_bending_angle_deg(series)
    assert theta[0] == pytest.approx(10.0) and np.isnan(theta[1]) and np.isnan(theta[2])
    np.testing.assert_allclose(
        series_bending_angle_deg(series, "RB 2", 3),
        [angle_between_by_matrices(q[0, 1], q[0, 2]), angle_between_by_matrices(q[1, 1], q[1, 2]), np.nan],
    )
