"""Metrics against values worked out by hand and the properties in docs/field-notes.md."""
import math

import numpy as np
import pytest

from evaluation import metrics as M
from geometry.transforms import make_T, quat_wxyz_to_matrix

RZ180 = np.diag([-1.0, -1.0, 1.0])


def test_add_and_adds_hand_values():
    pts = np.array([[1.0, 0, 0], [-1.0, 0, 0]])
    gt = make_T(np.eye(3), [0, 0, 1])
    # pure translation error of 1 cm: both metrics are 1 cm
    est = make_T(np.eye(3), [0.01, 0, 1])
    assert M.add(est, gt, pts) == pytest.approx(0.01)
    assert M.adds(est, gt, pts) == pytest.approx(0.01)
    # 180 deg about z swaps the two points: ADD 2 m, ADD-S 0
    flip = make_T(RZ180, [0, 0, 1])
    assert M.add(flip, gt, pts) == pytest.approx(2.0)
    assert M.adds(flip, gt, pts) == pytest.approx(0.0)
    # (R, t) pairs equal 4x4 poses
    assert M.add((RZ180, [0, 0, 1]), (np.eye(3), np.array([0, 0, 1.0])), pts) == pytest.approx(2.0)
    # ADD(S) follows the flag; the convention decides the flag
    assert M.add_or_adds(flip, gt, pts, symmetric=True) == pytest.approx(0.0)
    assert M.add_or_adds(flip, gt, pts, symmetric=M.is_symmetric("025_mug", "posecnn")) == pytest.approx(2.0)
    assert M.is_symmetric("025_mug", "bop") and M.is_symmetric("024_bowl", "densefusion")
    assert M.is_symmetric("x", {"x"}) and not M.is_symmetric("024_bowl", set())
    from recordings.catalogue import ObjectInfo, Symmetry
    assert M.is_symmetric(ObjectInfo(1, "can", 0.1, Symmetry("continuous")), "catalogue")
    assert not M.is_symmetric(ObjectInfo(2, "box", 0.1), "catalogue")
    with pytest.raises(ValueError):
        M.is_symmetric("024_bowl", "nope")


def test_adds_is_not_symmetric_in_its_arguments_and_bounded_by_add():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(200, 3)) * 0.05
    gt = make_T(quat_wxyz_to_matrix(rng.normal(size=4)), [0.0, 0.1, 0.8])
    est = make_T(quat_wxyz_to_matrix(rng.normal(size=4)), [0.01, 0.1, 0.82])
    assert M.adds(est, gt, pts) <= M.add(est, gt, pts)
    # brute force: mean over GT-posed points of the nearest estimate-posed point
    a, b = M.transform(gt, pts), M.transform(est, pts)
    brute = np.sqrt(((a[:, None] - b[None]) ** 2).sum(-1)).min(1).mean()
    assert M.adds(est, gt, pts) == pytest.approx(brute)


def test_missing_estimate_is_inf():
    pts = np.zeros((3, 3))
    for f in (M.add, M.adds):
        assert f(None, np.eye(4), pts) == math.inf
    assert M.projection_error(None, np.eye(4), pts, np.eye(3)) == math.inf
    assert M.vocap_auc([0.0, math.inf]) == pytest.approx(50.0)


def test_vocap_hand_worked():
    # n = 4; finite sorted 0.02, 0.04 with accuracies 1/4, 2/4; 0.2 and inf are infinite.
    # rec 0, .02, .04, .1 ; acc 0, .25, .5, .5 -> .02*.25 + .02*.5 + .06*.5 = .045 -> /0.1 = 45 %
    d = [0.04, 0.2, 0.02, math.inf]
    assert M.vocap_auc(d) == pytest.approx(45.0)
    assert M.exact_auc(d) == pytest.approx(35.0)          # (0.8 + 0.6 + 0 + 0) / 4
    assert M.vocap_auc(d) - M.exact_auc(d) == pytest.approx(100 * 0.04 / (0.1 * 4))
    assert M.vocap_auc([0.0] * 7) == pytest.approx(100.0)
    assert M.exact_auc([0.0] * 7) == pytest.approx(100.0)
    assert M.vocap_auc([0.5, math.inf]) == 0.0
    assert M.vocap_auc([0.1]) == pytest.approx(100.0)       # exactly 0.1 is kept (only > 0.1 -> inf)
    assert math.isnan(M.vocap_auc([]))


def test_vocap_minus_exact_property_with_ties():
    rng = np.random.default_rng(1)
    for n in (1, 5, 50):
        d = np.round(rng.uniform(0, 0.15, n), 3)             # rounding creates ties
        finite = d[d <= 0.1]
        dmax = finite.max() if finite.size else 0.0
        assert M.vocap_auc(d) - M.exact_auc(d) == pytest.approx(100 * dmax / (0.1 * n), abs=1e-9)


def test_share_below_and_linemod():
    assert M.share_below([0.01, 0.019, 0.02, math.inf]) == pytest.approx(50.0)
    assert M.linemod_success(0.009, 0.1) and not M.linemod_success(0.011, 0.1)


def test_projection_error_hand_value():
    K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    pts = np.array([[0.0, 0, 0], [0.1, 0, 0], [0, 0.1, 0]])      # all at the same depth (z = 0 in the model)
    gt = make_T(np.eye(3), [0, 0, 1.0])
    est = make_T(np.eye(3), [0.004, -0.003, 1.0])               # shift fx * (4, -3) mm / 1 m = (2, -1.5) px
    assert M.projection_error(est, gt, pts, K) == pytest.approx(2.5)
    assert M.projection_success([1.0, 2.5, 6.0, math.inf], (2, 5, 10)) == {2.0: 25.0, 5.0: 50.0, 10.0: 75.0}
