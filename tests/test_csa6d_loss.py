"""Point-matching loss, refiner loss and pose selection on hand-made cases."""
import math

import numpy as np
import pytest
import torch

import csa6d.loss as L
from evaluation import metrics
from csa6d.rotations import quat_wxyz_to_matrix
from geometry.transforms import make_T, quat_wxyz_to_matrix as np_quat


def _hyp(q, t, n):
    """Repeat one pose into N hypotheses: (1, N, 4), (1, N, 3)."""
    q = torch.as_tensor(q, dtype=torch.float64).reshape(1, 1, 4).expand(1, n, 4)
    t = torch.as_tensor(t, dtype=torch.float64).reshape(1, 1, 3).expand(1, n, 3)
    return q, t


def _target(model, q, t):
    return L.pose_points(model, quat_wxyz_to_matrix(torch.as_tensor(q, dtype=torch.float64))[None],
                         torch.as_tensor(t, dtype=torch.float64)[None])


@pytest.fixture
def model_points():
    g = torch.Generator().manual_seed(0)
    return (torch.rand(1, 40, 3, generator=g, dtype=torch.float64) - 0.5) * 0.1


def test_perfect_prediction_has_zero_distance(model_points):
    q, t = [0.9, 0.1, -0.3, 0.2], [0.05, -0.02, 0.7]
    target = _target(model_points, q, t)
    qn, tn = _hyp(q, t, 5)
    conf = torch.full((1, 5), 0.5, dtype=torch.float64)
    for sym in (False, True):
        res = L.pose_loss(qn, tn, conf, model_points, target, torch.tensor([sym]), w=0.01)
        assert float(res.dis.abs().max()) < 1e-9
        assert float(res.loss) == pytest.approx(-0.01 * math.log(0.5))


def test_translation_offset_and_confidence_term(model_points):
    q = [1.0, 0.0, 0.0, 0.0]
    target = _target(model_points, q, [0.0, 0.0, 0.5])
    qn, tn = _hyp(q, [0.02, 0.0, 0.5], 2)           # every model point is off by 2 cm
    conf = torch.tensor([[0.5, 0.25]], dtype=torch.float64)
    res = L.pose_loss(qn, tn, conf, model_points, target, torch.tensor([False]), w=0.01)
    torch.testing.assert_close(res.dis, torch.full((1, 2), 0.02, dtype=torch.float64))
    expected = np.mean([0.02 * 0.5 - 0.01 * math.log(0.5), 0.02 * 0.25 - 0.01 * math.log(0.25)])
    assert float(res.loss) == pytest.approx(expected)
    assert int(res.best[0]) == 0 and float(res.best_dis[0]) == pytest.approx(0.02)


def test_symmetric_matching_per_sample_flags():
    # A model symmetric under 180 deg about z: a predicted flip is perfect for a symmetric object.
    half = torch.tensor([[0.05, 0.01, 0.0], [0.02, -0.03, 0.01], [0.04, 0.02, -0.02]], dtype=torch.float64)
    flip = half * torch.tensor([-1.0, -1.0, 1.0], dtype=torch.float64)
    model = torch.cat([half, flip])[None].expand(2, 6, 3)
    target = model + torch.tensor([0.0, 0.0, 0.6], dtype=torch.float64)
    q = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=torch.float64).expand(2, 3, 4)      # 180 deg about z
    t = torch.tensor([0.0, 0.0, 0.6], dtype=torch.float64).expand(2, 3, 3)
    dis = L.matching_distances(q, t, model, target, torch.tensor([True, False]))
    assert float(dis[0].abs().max()) < 1e-12
    np_add = metrics.add(make_T(np_quat([0, 0, 0, 1]), [0, 0, 0.6]), make_T(np.eye(3), [0, 0, 0.6]), model[1].numpy())
    torch.testing.assert_close(dis[1], torch.full((3,), np_add, dtype=torch.float64))
    assert np_add > 0.04


@pytest.mark.parametrize("nn_method", ["cdist", "kdtree", "auto"])
def test_matching_against_numpy_reference_and_chunking(monkeypatch, nn_method):
    g = torch.Generator().manual_seed(2)
    model = torch.randn(2, 30, 3, generator=g) * 0.05
    target = model @ quat_wxyz_to_matrix(torch.randn(2, 4, generator=g)).transpose(1, 2) + 0.5
    q, t = torch.randn(2, 7, 4, generator=g), torch.randn(2, 7, 3, generator=g) * 0.01 + 0.5
    sym = torch.tensor([True, False])
    full = L.matching_distances(q, t, model, target, sym, nn_method)
    monkeypatch.setattr(L, "_CHUNK_ELEMENTS", 30 * 45)             # cdist chunks of 45 query points
    torch.testing.assert_close(L.matching_distances(q, t, model, target, sym, nn_method), full)
    for b in range(2):
        for i in range(7):
            R = np_quat(q[b, i].numpy())
            pred = model[b].numpy() @ R.T + t[b, i].numpy()
            tg = target[b].numpy()
            if sym[b]:   # each predicted point to its nearest target point
                d = np.sqrt(((pred[:, None] - tg[None]) ** 2).sum(-1)).min(1).mean()
            else:
                d = np.linalg.norm(pred - tg, axis=1).mean()
            assert float(full[b, i]) == pytest.approx(d, rel=1e-5, abs=1e-7)


def test_nearest_indices_methods_agree():
    g = torch.Generator().manual_seed(7)
    target, queries = torch.randn(300, 3, generator=g) * 0.05 + 0.6, torch.randn(2000, 3, generator=g) * 0.05 + 0.6
    a = L.nearest_indices(queries, target, "cdist")
    b = L.nearest_indices(queries, target, "kdtree")
    assert float((a == b).float().mean()) > 0.999            # float32 cdist may differ on near-ties only
    with pytest.raises(ValueError):
        L.nearest_indices(queries, target, "faiss")


def test_loss_gradients_flow():
    g = torch.Generator().manual_seed(4)
    model = torch.randn(2, 20, 3, generator=g) * 0.05
    target = model + 0.5
    q = torch.randn(2, 10, 4, generator=g, requires_grad=True)
    t = (torch.randn(2, 10, 3, generator=g) * 0.01 + 0.5).requires_grad_()
    c = torch.rand(2, 10, generator=g).clamp(0.05, 0.95).requires_grad_()
    res = L.pose_loss(q, t, c, model, target, torch.tensor([True, False]))
    res.loss.backward()
    for x in (q, t, c):
        assert x.grad is not None and bool(torch.isfinite(x.grad).all()) and float(x.grad.abs().sum()) > 0


def test_select_best_and_refiner_loss():
    q = torch.tensor([[[1.0, 0, 0, 0], [0, 1.0, 0, 0]]])
    t = torch.tensor([[[0.0, 0, 1], [0.0, 0, 2]]])
    qb, tb, cb, idx = L.select_best(q, t, torch.tensor([[0.2, 0.9]]))
    assert idx.tolist() == [1] and torch.equal(qb, q[:, 1]) and torch.equal(tb, t[:, 1]) and float(cb) == pytest.approx(0.9)

    # The refiner sees the target in the current estimate's frame; the right residual scores 0.
    g = torch.Generator().manual_seed(5)
    model = torch.randn(1, 25, 3, generator=g, dtype=torch.float64) * 0.05
    q_gt = torch.tensor([[0.8, 0.2, 0.4, -0.1]], dtype=torch.float64)
    t_gt = torch.tensor([[0.1, 0.0, 0.7]], dtype=torch.float64)
    target = L.pose_points(model, quat_wxyz_to_matrix(q_gt), t_gt)
    points = target[:, :10]
    q_est = torch.tensor([[0.9, 0.2, 0.3, 0.0]], dtype=torch.float64)
    t_est = torch.tensor([[0.11, 0.01, 0.69]], dtype=torch.float64)
    target_est = L.to_pose_frame(target, q_est, t_est)
    points_est = L.to_pose_frame(points, q_est, t_est)
    # residual T_est_gt = T_cam_est^-1 T_cam_gt
    T_est = make_T(np_quat(q_est[0].numpy()), t_est[0].numpy())
    T_gt = make_T(np_quat(q_gt[0].numpy()), t_gt[0].numpy())
    D = np.linalg.inv(T_est) @ T_gt
    from geometry.transforms import matrix_to_quat_wxyz
    dq = torch.as_tensor(matrix_to_quat_wxyz(D[:3, :3]))[None]
    dt = torch.as_tensor(D[:3, 3])[None]
    step = L.refiner_loss(dq, dt, model, target_est, points_est, torch.tensor([False]))
    assert float(step.loss) < 1e-9
    # after the step, target coincides with the model points in the new frame
    torch.testing.assert_close(step.target, model, atol=1e-9, rtol=0)
    wrong = L.refiner_loss(dq, dt + torch.tensor([[0.0, 0.03, 0.0]], dtype=torch.float64), model, target_est,
                           points_est, torch.tensor([False]))
    assert float(wrong.dis[0]) == pytest.approx(0.03)
