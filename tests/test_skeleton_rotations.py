"""Rotation vectors to and from matrices (skeleton_ik.rotations) against scipy's."""

import numpy as np
from scipy.spatial.transform import Rotation

from skeleton_ik.rotations import matrix_from_rotvec, quaternion_from_matrix, rotvec_from_matrix


def test_the_maps_equal_scipys_from_tiny_to_nearly_half_turns():
    rng = np.random.default_rng(0)
    for angle in (0.0, 1e-9, 1e-5, 0.1, 1.0, 2.5, 3.0, np.pi - 1e-6):
        for _ in range(20):
            axis = rng.normal(size=3)
            rotvec = angle * axis / np.linalg.norm(axis)
            R = Rotation.from_rotvec(rotvec).as_matrix()
            np.testing.assert_allclose(matrix_from_rotvec(rotvec), R, atol=1e-14)
            np.testing.assert_allclose(rotvec_from_matrix(R), rotvec, atol=1e-9)
            x, y, z, w = Rotation.from_matrix(R).as_quat()
            q = np.array([w, x, y, z]) * (1.0 if w >= 0 else -1.0)
            np.testing.assert_allclose(quaternion_from_matrix(R), q, atol=1e-12)
    for R in Rotation.random(50, random_state=1).as_matrix():
        np.testing.assert_allclose(matrix_from_rotvec(rotvec_from_matrix(R)), R, atol=1e-13)
