import numpy as np
import pytest

from darnn.inputs import PIXEL_MEANS, make_input, normals
from darnn.metrics import ConfusionMatrix, paired_bootstrap
from scenegen.geometry import intrinsics_matrix


def test_confusion_matrix_iou_known_answer():
    cm = ConfusionMatrix(4)
    truth = np.array([0, 0, 1, 1, 1, 2])
    pred = np.array([0, 1, 1, 1, 2, 2])
    cm.update(truth, pred)
    # class 0: TP 1, FP 0, FN 1 -> 1/2; class 1: TP 2, FP 1, FN 1 -> 1/2; class 2: TP 1, FP 1, FN 0 -> 1/2
    np.testing.assert_allclose(cm.iou()[:3], [0.5, 0.5, 0.5])
    assert np.isnan(cm.iou()[3])  # absent from truth and prediction: left out of the mean
    assert cm.mean_iou() == pytest.approx(0.5)
    cm.update(np.array([3, 255]), np.array([0, 3]))  # 255 is ignored
    assert cm.iou()[3] == 0.0 and cm.matrix.sum() == 7 and cm.pixel_accuracy() == pytest.approx(4 / 7)


def test_confusion_matrix_mask():
    cm = ConfusionMatrix(2)
    cm.update(np.array([[1, 1], [0, 0]]), np.array([[1, 0], [0, 1]]), mask=np.array([[1, 0], [1, 0]]))
    np.testing.assert_allclose(cm.iou(), [1.0, 1.0])


def test_inputs_have_no_nans_with_holes_and_right_shapes():
    K = intrinsics_matrix(50, 50, 15.5, 11.5)
    depth = np.full((24, 32), 1.5, np.float32)
    depth[5:9, 5:12] = 0  # a hole
    color = np.full((24, 32, 3), 200, np.uint8)
    for m, c in (("rgb", 3), ("depth", 3), ("normal", 3), ("rgbd", 6)):
        x = make_input(m, color, depth, K)
        assert x.shape == (c, 24, 32) and x.isfinite().all()
    assert np.allclose(make_input("rgb", color, depth, K)[:, 0, 0].numpy(), 200 - PIXEL_MEANS)
    d = make_input("depth", color, depth, K)[0].numpy() + PIXEL_MEANS[0]
    assert d.max() == pytest.approx(255.0) and d[6, 6] == pytest.approx(0.0)


def test_normals_of_a_fronto_parallel_plane_face_the_camera():
    K = intrinsics_matrix(50, 50, 15.5, 11.5)
    n = normals(np.full((24, 32), 2.0, np.float32), K)
    np.testing.assert_allclose(n[1:-1, 1:-1], np.broadcast_to([0, 0, -1], (22, 30, 3)), atol=1e-9)
    assert (n[0] == 0).all()
    with pytest.raises(ValueError, match="unknown input"):
        make_input("lidar", np.zeros((2, 2, 3), np.uint8), np.zeros((2, 2)), K)


def test_paired_bootstrap_of_two_videos_has_the_known_interval():
    from darnn.metrics import paired_bootstrap

    def mean_iou_of(matrix):
        cm = ConfusionMatrix(2)
        cm.matrix += matrix
        return cm.mean_iou()

    # two videos, two classes; a is perfect on both, b confuses all of video 1's class-1 pixels
    v0 = np.array([[50, 0], [0, 50]])
    v1 = np.array([[80, 0], [0, 20]])
    v1_bad = np.array([[80, 0], [20, 0]])
    a, b = np.stack([v0, v1]), np.stack([v0, v1_bad])
    r = paired_bootstrap(a, b, samples=4000, seed=0)
    assert r["difference"] == pytest.approx(mean_iou_of(v0 + v1) - mean_iou_of(v0 + v1_bad))
    # resamples are {v0, v0}, {v0, v1}, {v1, v1}: the interval's ends are the two extreme draws
    assert r["low"] == pytest.approx(0.0)  # both draws v0: no difference
    assert r["high"] == pytest.approx(1.0 - mean_iou_of(2 * v1_bad))
    assert r["videos"] == 2 and r["seeds"] == 1
    same = paired_bootstrap(a, a)
    assert same["difference"] == same["low"] == same["high"] == 0.0
    # seeds: (S, V, n, n); the difference is the seeds' mean
    two = paired_bootstrap(np.stack([a, a]), np.stack([b, a]))
    assert two["difference"] == pytest.approx(r["difference"] / 2) and two["seeds"] == 2
    with pytest.raises(ValueError, match="same videos and classes"):
        paired_bootstrap(a, b[:1])


def test_the_interval_holds_the_seed_to_seed_spread():
    """Two paired seeds whose differences are d0 on every video and d1 on every video: resampling videos alone
    changes nothing, resampling seeds gives d0, (d0 + d1) / 2 or d1 (1/4, 1/2, 1/4): the interval is [d0, d1]."""
    from darnn.metrics import paired_bootstrap

    def miou(m):
        cm = ConfusionMatrix(2)
        cm.matrix += m
        return cm.mean_iou()

    perfect, half = np.array([[50, 0], [0, 50]]), np.array([[50, 0], [25, 25]])
    base = np.array([[50, 0], [40, 10]])
    videos = 6
    a = np.stack([np.stack([perfect] * videos), np.stack([half] * videos)])  # (2 seeds, 6 videos, 2, 2)
    b = np.stack([np.stack([base] * videos)] * 2)
    d0, d1 = miou(perfect) - miou(base), miou(half) - miou(base)
    r = paired_bootstrap(a, b, samples=4000, seed=0)
    assert r["difference"] == pytest.approx((d0 + d1) / 2) and r["seeds"] == 2
    assert r["low"] == pytest.approx(min(d0, d1)) and r["high"] == pytest.approx(max(d0, d1))
    # with one seed nothing is drawn over seeds: the interval is the videos' alone (here of zero width)
    one = paired_bootstrap(a[0], b[0], samples=500)
    assert one["low"] == one["high"] == pytest.approx(d0)


def test_paired_bootstrap_of_one_class_and_of_unequal_seed_counts():
    # class 1's IoU: video 0 perfect in both; video 1 perfect in a, class 1 all missed in b
    good = np.array([[5, 0], [0, 5]])
    missed = np.array([[5, 0], [5, 0]])
    a, b = np.stack([good, good]), np.stack([good, missed])
    r = paired_bootstrap(a, b, samples=500, cls=1)
    assert r["difference"] == pytest.approx(1.0 - 5 / 10)  # b: 5 TP of class 1 over 10 true
    assert r["low"] == pytest.approx(0.0) and r["high"] == pytest.approx(1.0)  # both draws v0 / both v1
    # a with two identical seeds against b with one: the seeds' means are compared
    r2 = paired_bootstrap(np.stack([a, a]), b, samples=500, cls=1)
    assert r2["difference"] == pytest.approx(r["difference"]) and r2["seeds"] == 2


def test_metrics_of_nothing_are_nan_not_errors():
    from darnn.metrics import class_iou, mean_precision_recall, paired_bootstrap

    cm = ConfusionMatrix(3)
    cm.update(np.zeros(0, np.int64), np.zeros(0, np.int64))  # no pixels at all
    assert np.isnan(cm.iou()).all() and np.isnan(cm.mean_iou()) and np.isnan(cm.pixel_accuracy())
    cm.update(np.full(4, 255), np.zeros(4))  # only ignored pixels: still nothing counted
    assert cm.matrix.sum() == 0
    assert np.isnan(class_iou(np.zeros((3, 3), np.int64))).all()
    p, r = mean_precision_recall(np.zeros((4, 3)))  # no class present: NaN precision and recall
    assert np.isnan(p) and np.isnan(r)
    # a class present in one video only: resamples without that video have no IoU for it and are left out
    v0 = np.array([[5, 0], [0, 0]])  # class 1 absent
    v1 = np.array([[5, 0], [0, 5]])
    v1_bad = np.array([[5, 0], [5, 0]])
    res = paired_bootstrap(np.stack([v0, v1]), np.stack([v0, v1_bad]), samples=400, cls=1)
    assert res["difference"] == pytest.approx(1.0) and res["low"] == res["high"] == pytest.approx(1.0)
    # absent from every video: no resample has it, the interval is NaN, not an error
    none = paired_bootstrap(np.stack([v0, v0]), np.stack([v0, v0]), samples=50, cls=1)
    assert np.isnan(none["difference"]) and np.isnan(none["low"]) and np.isnan(none["high"])
