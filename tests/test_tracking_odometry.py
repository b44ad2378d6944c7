"""Camera odometry on an analytically rendered depth scene; the ego-motion abstraction."""
import numpy as np
import pytest

from tracking import EgoMotionSource, OdometryConfig
from tracking.errors import OdometryError
from geometry.lie import rotation_angle, se3_exp
from geometry.camera import backproject
from tracking.odometry import CameraOdometry, EgoMotion


H, W = 240, 320
K = np.array([[260.0, 0, 160.0], [0, 260.0, 120.0], [0, 0, 1]])
PLANES = [((0, 0, 1), 1.5), ((0, 1, 0), 0.4), ((1, 0, 0), -0.6), ((1, 0, 0), 0.7), ((0, 1, 0), -0.5)]
BOX = (np.array([-0.1, 0.1, 0.9]), np.array([0.2, 0.4, 1.2]))


def render(T_world_cam, box=BOX):
    """z-depth (H, W) float32 in metres of a room corner (5 planes) with a box, camera at T_world_cam."""
    v, u = np.mgrid[0:H, 0:W]
    d = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones((H, W))], -1).reshape(-1, 3)
    R, o = T_world_cam[:3, :3], T_world_cam[:3, 3]
    dw = d @ R.T
    t = np.full(len(d), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for n, c in PLANES:
            n = np.array(n, float)
            ti = (c - o @ n) / (dw @ n)
            ti[~(ti > 0)] = np.inf
            t = np.minimum(t, ti)
        if box is not None:
            t1, t2 = (box[0] - o) / dw, (box[1] - o) / dw
            tn, tf = np.nanmax(np.minimum(t1, t2), 1), np.nanmin(np.maximum(t1, t2), 1)
            hit = (tn <= tf) & (tn > 0)
            t = np.where(hit, np.minimum(t, tn), t)
    return t.reshape(H, W).astype(np.float32)   # ray z component is 1, so t is the z-depth


def test_backproject_inverts_the_pinhole_and_masks():
    depth = np.full((4, 5), 2.0, np.float32)
    depth[0, 0] = 0.0
    depth[1, 1] = np.nan
    Kt = np.array([[2.0, 0, 2.0], [0, 2.0, 1.5], [0, 0, 1]])
    mask = np.zeros((4, 5), bool)
    mask[3, 4] = True
    p = backproject(depth, Kt, mask)
    assert len(p) == 17 and np.allclose(p[:, 2], 2.0)
    rows, cols = np.nonzero((depth > 0) & ~mask)
    assert np.allclose(p @ Kt.T / p[:, 2:3], np.c_[cols, rows, np.ones(17)])
    with pytest.raises(ValueError, match="mask has shape"):
        backproject(depth, Kt, np.zeros((3, 3), bool))


def test_odometry_recovers_known_camera_motion():
    rng = np.random.default_rng(0)
    odo = CameraOdometry(OdometryConfig(max_num_threads=1))
    T_gt = np.eye(4)
    errs = []
    for k in range(8):
        if k:
            T_gt = T_gt @ se3_exp(np.r_[rng.normal(0, 0.004, 3), rng.normal(0, 0.001, 3) + [0.002, 0, 0]])
        depth = render(T_gt)
        mask = np.zeros((H, W), bool)
        mask[100:140, 150:190] = True          # an "object" removed from the background
        T = odo.update(depth, K, mask)
        E = np.linalg.inv(T_gt) @ T
        errs.append((np.linalg.norm(E[:3, 3]), np.degrees(rotation_angle(E[:3, :3]))))
    errs = np.array(errs)
    assert np.linalg.norm(T_gt[:3, 3]) > 0.012
    assert errs[:, 0].max() < 0.005 and errs[:, 1].max() < 0.5
    assert odo.last_num_points == 10000


def test_ego_motion_sources():
    assert np.allclose(EgoMotion().camera_pose(), np.eye(4))
    given = EgoMotion(EgoMotionSource.GIVEN)
    T = se3_exp(np.array([0.1, 0, 0, 0.2, 0, 0]))
    assert np.allclose(given.camera_pose(T_world_cam=T), T)
    with pytest.raises(OdometryError):
        given.camera_pose()
    odo = EgoMotion(EgoMotionSource.ODOMETRY, OdometryConfig(max_num_threads=1))
    with pytest.raises(OdometryError):
        odo.camera_pose()
    assert np.allclose(odo.camera_pose(depth_m=render(np.eye(4)), K=K), np.eye(4))
    with pytest.raises(OdometryError):
        odo.camera_pose(depth_m=np.zeros((H, W), np.float32), K=K)
