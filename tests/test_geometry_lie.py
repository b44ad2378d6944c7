"""SO(3)/SE(3) maps: round trips, small angles, near pi, Jacobians against finite differences."""
import math

import numpy as np
import pytest

from geometry.lie import (hat, project_to_so3, rotation_angle, rotation_angle_batch, se3_adjoint, se3_exp,
                          se3_inv, se3_log, se3_right_jacobian, so3_exp, so3_left_jacobian,
                          so3_left_jacobian_inv, so3_log, so3_right_jacobian, so3_right_jacobian_inv, vee)

rng = np.random.default_rng(42)


def _unit(v):
    return v / np.linalg.norm(v)


@pytest.mark.parametrize("angle", [0.0, 1e-12, 1e-9, 1e-6, 1e-4, 1e-3, 0.1, 1.0, 2.0, 3.0,
                                   math.pi - 1e-3, math.pi - 1e-6, math.pi - 1e-9])
def test_so3_round_trip_over_angles(angle):
    for _ in range(20):
        w = angle * _unit(rng.normal(size=3))
        R = so3_exp(w)
        assert np.allclose(R.T @ R, np.eye(3), atol=1e-12) and np.linalg.det(R) > 0
        w2 = so3_log(R)
        assert np.allclose(so3_exp(w2), R, atol=1e-12)
        assert np.allclose(w2, w, atol=1e-9 if angle < math.pi - 1e-4 else 2e-5)


def test_so3_log_exactly_pi_gives_a_valid_log():
    for axis in (np.array([1.0, 0, 0]), np.array([0, 0, 1.0]), _unit(np.array([1.0, -2.0, 0.5]))):
        R = so3_exp(math.pi * axis)
        w = so3_log(R)
        assert np.isclose(np.linalg.norm(w), math.pi)
        assert np.allclose(so3_exp(w), R, atol=1e-12)
        assert np.isclose(abs(_unit(w) @ axis), 1.0)


def test_small_angle_matches_first_order():
    w = np.array([1e-7, -2e-7, 3e-7])
    assert np.allclose(so3_exp(w), np.eye(3) + hat(w), atol=1e-14)
    assert np.allclose(so3_log(np.eye(3) + hat(w)), w, atol=1e-13)


def test_hat_vee():
    a, b = rng.normal(size=3), rng.normal(size=3)
    assert np.allclose(hat(a) @ b, np.cross(a, b))
    assert np.allclose(vee(hat(a)), a)


@pytest.mark.parametrize("angle", [0.0, 1e-8, 1e-3, 0.5, 2.5, math.pi - 1e-4])
def test_se3_round_trip(angle):
    for _ in range(20):
        xi = np.r_[angle * _unit(rng.normal(size=3)), rng.normal(size=3)]
        T = se3_exp(xi)
        assert np.allclose(se3_exp(se3_log(T)), T, atol=1e-10)
        if angle < math.pi - 1e-3:
            assert np.allclose(se3_log(T), xi, atol=1e-9)
        assert np.allclose(se3_inv(T) @ T, np.eye(4), atol=1e-12)


def test_se3_pure_translation_and_rotation():
    T = se3_exp(np.array([0, 0, 0, 0.1, -0.2, 0.3]))
    assert np.allclose(T[:3, :3], np.eye(3)) and np.allclose(T[:3, 3], [0.1, -0.2, 0.3])
    T = se3_exp(np.array([0, 0, math.pi / 2, 0, 0, 0]))
    assert np.allclose(T[:3, :3] @ [1, 0, 0], [0, 1, 0])


def test_left_jacobian_inverse_and_right():
    for ang in (1e-5, 0.3, 2.0):
        w = ang * _unit(rng.normal(size=3))
        assert np.allclose(so3_left_jacobian(w) @ so3_left_jacobian_inv(w), np.eye(3), atol=1e-10)
        assert np.allclose(so3_right_jacobian(w) @ so3_right_jacobian_inv(w), np.eye(3), atol=1e-10)


def test_so3_right_jacobian_finite_difference():
    w = np.array([0.3, -0.7, 0.4])
    J = so3_right_jacobian(w)
    eps = 1e-6
    for i in range(3):
        d = np.zeros(3)
        d[i] = eps
        num = so3_log(so3_exp(w).T @ so3_exp(w + d)) / eps
        assert np.allclose(num, J[:, i], atol=1e-5)


def test_se3_right_jacobian_finite_difference():
    xi = np.array([0.05, -0.03, 0.02, 0.01, 0.004, -0.02])
    J = se3_right_jacobian(xi)
    eps = 1e-6
    for i in range(6):
        d = np.zeros(6)
        d[i] = eps
        num = se3_log(se3_inv(se3_exp(xi)) @ se3_exp(xi + d)) / eps
        assert np.allclose(num, J[:, i], atol=1e-5)


def test_adjoint_identity():
    T = se3_exp(rng.normal(size=6))
    xi = rng.normal(size=6) * 0.3
    assert np.allclose(T @ se3_exp(xi) @ se3_inv(T), se3_exp(se3_adjoint(T) @ xi), atol=1e-10)


def test_rotation_angle_accurate_near_zero_and_pi():
    for ang in (1e-9, 1e-5, 0.7, math.pi - 1e-7):
        R = so3_exp(ang * _unit(rng.normal(size=3)))
        assert abs(rotation_angle(R) - ang) < 1e-9
    Rs = np.stack([so3_exp([0, 0, a]) for a in (0.1, 0.2)])
    assert np.allclose(rotation_angle_batch(Rs), [0.1, 0.2])


def test_project_to_so3():
    R = so3_exp([0.2, 0.1, -0.3])
    M = R + 1e-3 * rng.normal(size=(3, 3))
    P = project_to_so3(M)
    assert np.allclose(P.T @ P, np.eye(3), atol=1e-12) and rotation_angle(P.T @ R) < 3e-3


def test_check_rigid_names_what_is_wrong_and_the_fitting_needs_no_filterpy():
    import subprocess
    import sys
    from geometry.transforms import check_rigid
    T = np.eye(4)
    assert check_rigid(T).dtype == np.float64
    with pytest.raises(KeyError, match="initial pose: not a rigid transform"):
        check_rigid(np.diag([1.0, 1.0, -1.0, 1.0]), "initial pose", KeyError)     # a reflection
    with pytest.raises(ValueError, match="expected a finite 4x4"):
        check_rigid(np.full((4, 4), np.nan))
    # the estimate stage's ICP does not pay for filterpy / scipy.stats (~2 s) on its first frame
    code = "import sys, fitting.refine, fitting.search; print('filterpy' in sys.modules, 'scipy.stats' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["False", "False"]
