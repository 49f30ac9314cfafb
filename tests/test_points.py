"""3D point precision / recall (Table 4): per video, and pooled over videos by counts; the system runtime rows."""
import numpy as np
import pytest

from benchmark.tables import points_table, runtime_table
from darnn.kinfu.semantic import precision_recall


def test_precision_recall_known_answer_with_unlabelled_points():
    truth = np.array([1, 1, 1, 1, 2, 2, 3, 3])
    pred = np.array([1, 1, 2, -1, 2, 1, 1, 1])  # class 3 never predicted; one class-1 point unlabelled
    pr = precision_recall(truth, pred, [1, 2, 3])
    assert pr[1] == {"precision": 2 / 5, "recall": 2 / 4, "points": 4, "predicted": 5, "correct": 2}
    assert pr[2]["precision"] == 1 / 2 and pr[2]["recall"] == 1 / 2
    assert np.isnan(pr[3]["precision"]) and pr[3]["recall"] == 0 and pr[3]["predicted"] == 0


def _video(truth, pred, names):
    pr = precision_recall(np.array(truth), np.array(pred), sorted(set(truth)))
    return {"points_3d": {"per_class": {names[c]: v for c, v in pr.items()}}}


def test_pooled_precision_counts_the_wrong_predictions_of_a_video_with_none_right():
    names = {1: "table", 2: "can"}
    # video a: 2 cans, both labelled can; video b: 2 table points labelled can and no can right there
    a = _video([2, 2, 1, 1], [2, 2, 1, 1], names)
    b = _video([1, 1, 1, 1, 2], [2, 2, 1, 1, 1], names)
    results = {"classes": ["background", "table", "can"], "mapping": {"gt": {"a": a, "b": b}}}
    rows = {r[0]: r[1] for r in points_table(results).rows}
    # can: 2 correct of 4 predicted (b's two wrong ones count), 2 of 3 true; table: 4 of 5, 4 of 6
    assert rows["Can"] == "50.0 / 66.7" and rows["Table"] == "80.0 / 66.7"
    assert rows["MEAN"] == "65.0 / 66.7"


def test_runtime_table_has_one_system_row_per_pose_source_with_medians():
    def video(fps, network, integrate):  # fusion = integrate and raycast in series
        return {"fps": fps, "stage_fps": {"network": network, "track": None, "integrate": integrate, "raycast": integrate}}

    results = {"cells": {}, "mapping": {"gt": {"a": video(1.0, 2.0, 10.0), "b": video(3.0, 4.0, 30.0),
                                               "c": video(2.0, 9.0, 20.0)}}}
    (row,) = runtime_table(results).rows
    assert row[0] == "system, gt poses (3 videos, medians): network 4.0, tracking -, fusion 10.0 frames/s"
    assert row[1] is None and row[2] == 2.0  # the whole system's frames/s is inference, not training


def test_mean_precision_recall_bootstrap_known_answers():
    from darnn.metrics import precision_recall_bootstrap

    alike = np.array([[[2, 4, 5]]] * 3)  # (videos, classes, (correct, predicted, true)): every resample the same
    ci = precision_recall_bootstrap(alike, samples=200)
    assert ci["precision"] == {"value": 0.5, "low": 0.5, "high": 0.5} and ci["videos"] == 3
    assert ci["recall"]["low"] == ci["recall"]["high"] == ci["recall"]["value"] == 0.4
    # one video right, one wrong: resamples give 1, 0.5 or 0 (aa, ab, bb), so the 95% interval is [0, 1]
    ci = precision_recall_bootstrap(np.array([[[1, 1, 1]], [[0, 1, 1]]]), samples=2000)
    assert ci["precision"] == {"value": 0.5, "low": 0.0, "high": 1.0}
    # a class only video b has: resamples without b score class 0 alone, not a NaN or a 0 for class 1
    ci = precision_recall_bootstrap(np.array([[[1, 1, 1], [0, 0, 0]], [[1, 2, 1], [1, 1, 2]]]), samples=500)
    assert np.isclose(ci["precision"]["value"], (2 / 3 + 1) / 2) and np.isclose(ci["recall"]["value"], 0.75)
    assert ci["precision"]["high"] == 1.0 and ci["recall"]["high"] == 1.0 and ci["recall"]["low"] >= 0.5


def test_points_table_has_the_means_interval_over_videos():
    names = {1: "table", 2: "can"}
    a = _video([2, 2, 1, 1], [2, 2, 1, 1], names)  # all right
    b = _video([1, 1, 2, 2], [2, 2, 1, 1], names)  # all wrong
    results = {"classes": ["background", "table", "can"], "mapping": {"gt": {"a": a, "b": b}}}
    rows = {r[0]: r[1] for r in points_table(results).rows}
    assert rows["MEAN"] == "50.0 / 50.0" and rows["MEAN, 95% CI over videos"] == "[0.0, 100.0] / [0.0, 100.0]"


def test_paired_bootstrap_of_two_runs_table_4_on_the_videos_both_fused():
    from benchmark.compare import _points_rows
    from darnn.metrics import precision_recall_bootstrap

    counts = np.array([[[1, 2, 2]], [[3, 3, 4]], [[0, 1, 2]]])
    same = precision_recall_bootstrap(counts, 500, minus=counts)  # a run against itself: 0, every resample
    assert same["recall"] == same["precision"] == {"value": 0.0, "low": 0.0, "high": 0.0}
    names = {1: "table", 2: "can"}
    right, wrong = _video([2, 2, 1, 1], [2, 2, 1, 1], names), _video([2, 2, 1, 1], [1, 1, 1, 1], names)
    a = {"classes": ["background", "table", "can"], "mapping": {"gt": {"v1": wrong, "v2": right}}}
    b = {"classes": a["classes"], "mapping": {"gt": {"v1": right, "v2": right, "v3": right}}}  # v3: B's alone
    rows = {r[1]: r for r in _points_rows(a, b, 1000)}
    assert rows["MEAN recall"][0] == "3D points, gt poses (2 videos)"
    # A: table 4 of 4, can 2 of 4 -> mean recall 75; B: 100 -> +25, and every resample has B >= A
    assert rows["MEAN recall"][2:5] == [75.0, 100.0, 25.0] and rows["MEAN recall"][5] == 0.0
    with pytest.raises(ValueError, match="same videos"):
        precision_recall_bootstrap(counts, 10, minus=counts[:2])


def test_the_tidy_table_has_table_4_per_class_and_the_means_interval():
    from benchmark.results import tidy

    names = {1: "table", 2: "can"}
    a = _video([2, 2, 1, 1], [2, 2, 1, 1], names)
    b = _video([1, 1, 2, 2], [2, 2, 1, 1], names)
    results = {"preset": {"name": "hand"}, "seed": 3, "classes": ["background", "table", "can"], "cells": {},
               "mapping": {"gt": {"a": a, "b": b}}}
    df = tidy(results, "r").set_index(["class", "metric"])
    assert df.loc[("can", "point_recall_gt"), "value"] == 0.5 and df.loc[("table", "point_precision_gt"), "value"] == 0.5
    mean = df.loc[("mean", "point_recall_gt")]
    assert (mean["value"], mean["low"], mean["high"], mean["seed"]) == (0.5, 0.0, 1.0, 3)
    assert np.isnan(df.loc[("can", "point_recall_gt"), "low"])  # per class: no interval
    assert ("background", "point_recall_gt") not in df.index


def test_the_mapping_ablations_are_paired_differences_against_the_plain_map():
    from benchmark.points import ablation_comparisons, map_iou_2d, scored_mapping, source_text

    names = {1: "table", 2: "can"}
    plain = {v: _video([1, 1, 2, 2], [1, 1, 1, 1], names) for v in "abc"}  # cans called table: can recall 0
    better = {v: _video([1, 1, 2, 2], [1, 1, 2, 2], names) for v in "abc"}  # every point right
    for st, iou in zip(list(plain.values()) + list(better.values()), [0.4, 0.5, 0.6, 0.9, 0.9, 0.9]):
        st["map_labels_2d"] = {"mean_iou": iou}
    results = {"classes": ["background", "table", "can"],
               "mapping": {"gt": plain, "gt+bayes": better, "gt+every2": plain, "icp": {"a": {"fps": 1.0}}}}
    assert list(scored_mapping(results)) == ["gt", "gt+bayes", "gt+every2"]  # icp has no points scored
    ab = ablation_comparisons(results)
    assert set(ab) == {"gt+bayes", "gt+every2"}
    # plain: table precision 2/4, can never predicted -> mean precision 0.5; recall (1 + 0) / 2 = 0.5
    assert ab["gt+bayes"]["precision"]["value"] == pytest.approx(0.5)
    assert ab["gt+bayes"]["recall"]["value"] == pytest.approx(0.5)
    assert ab["gt+bayes"]["recall"]["low"] == pytest.approx(0.5)  # alike videos: no spread
    assert ab["gt+every2"]["recall"] == {"value": 0.0, "low": 0.0, "high": 0.0}
    assert map_iou_2d(plain) == pytest.approx(0.5) and map_iou_2d(results["mapping"]["icp"]) is None
    assert source_text("gt+every2") == "gt poses, labels every 2nd frame"
    rows = {r[0]: r for r in points_table(results).rows}
    assert rows["minus gt poses (95% CI)"][1:] == ["", "+50.0 [+50.0, +50.0] / +50.0 [+50.0, +50.0]",
                                                  "+0.0 [+0.0, +0.0] / +0.0 [+0.0, +0.0]"]
    assert rows["2D mean IoU of the map (%)"][1:] == ["50.0", "90.0", "50.0"]


def _look(eye, target):
    """(4, 4) camera to world at ``eye`` looking at ``target`` (x right, y down, z forward), world z up."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    pose = np.eye(4)
    pose[:3, :3] = np.stack([x, np.cross(z, x), z], 1)
    pose[:3, 3] = eye
    return pose


def test_vote_point_labels_known_answer():
    """Points on a wall at 1 m: each takes the most frequent of the labels at its pixel over the frames
    where the frame's depth agrees with it; a frame whose depth disagrees casts no vote; a point behind
    the wall (occluded) and one behind the camera are never visible."""
    from darnn.kinfu.semantic import visible, vote_point_labels

    K = np.array([[10.0, 0, 3.5], [0, 10.0, 2.5], [0, 0, 1]])  # 8x6 pixels
    x = (np.arange(8) - 3.5) / 10.0
    wall = np.stack([x, np.zeros(8), np.ones(8)], 1)  # row v = 2.5 -> rounds to pixel row 2
    pts = np.concatenate([wall, [[0.05, 0.0, 1.5], [0.0, 0.0, -1.0]]])
    depth = np.ones((6, 8), np.float32)
    split = np.where(np.arange(8) < 4, 1, 2)[None].repeat(6, 0)
    frames = [split, split, np.full((6, 8), 3)]
    depths = [depth, depth, depth * 2]  # the third frame's depth disagrees: no votes
    seen, labels = vote_point_labels(pts, depths, np.stack([np.eye(4)] * 3), K, iter(frames), 4)
    assert seen.tolist() == [True] * 8 + [False, False]
    assert labels.tolist() == [1, 1, 1, 1, 2, 2, 2, 2, -1, -1]
    assert visible(pts, depths, np.stack([np.eye(4)] * 3), K, 0.005).tolist() == seen.tolist()


def test_vote_point_labels_over_the_cubes_in_view_equal_the_whole_cloud(monkeypatch):
    """A room-sized cloud (60,000 points, so the cubes in view are used) seen by cameras inside it, one
    looking at a wall, one into a corner, one up at the ceiling's edge: the same visibility and votes
    as projecting every point in every frame."""
    from darnn.kinfu import semantic
    from scenegen.layouts import cloud

    rng = np.random.default_rng(0)
    n = 60_000
    face = rng.integers(0, 6, n)
    pts = rng.uniform([-2, -2, 0], [2, 2, 3], (n, 3))
    for axis, (lo, hi) in enumerate([(-2, 2), (-2, 2), (0, 3)]):  # on the six faces of a 4 x 4 x 3 m box
        pts[face == 2 * axis, axis], pts[face == 2 * axis + 1, axis] = lo, hi
    K = np.array([[40.0, 0, 31.5], [0, 40.0, 23.5], [0, 0, 1]])  # 64x48
    poses = np.stack([_look([0, 0, 1.5], [2, 0, 1.5]), _look([0.5, 0.5, 1.2], [-2, -2, 0]),
                      _look([-1, 1, 1.6], [1.9, -1.9, 3.0])])
    depths = [cloud.zbuffer(cloud.to_camera(pts, p), np.zeros(n, np.int64), K, 48, 64, 0.05)[0] for p in poses]
    depths = [np.where(np.isfinite(d), d, 0.0).astype(np.float32) for d in depths]
    frames = [rng.integers(-1, 5, (48, 64)) for _ in poses]
    assert semantic._cells(pts) is not None
    culled = semantic.vote_point_labels(pts, depths, poses, K, iter(frames), 5)
    seen_culled = semantic.visible(pts, depths, poses, K, 0.005)
    monkeypatch.setattr(semantic, "_cells", lambda points: None)
    whole = semantic.vote_point_labels(pts, depths, poses, K, iter(frames), 5)
    assert np.array_equal(culled[0], whole[0]) and np.array_equal(culled[1], whole[1])
    assert np.array_equal(seen_culled, semantic.visible(pts, depths, poses, K, 0.005))
    assert 1000 < whole[0].sum() < 0.5 * n and (whole[1] >= 0).sum() > 500
    # the projections kept for a video's next map (Projections) give the same answer, made once
    proj = semantic.Projections(pts, depths, poses, K, None)
    calls = []
    monkeypatch.setattr(semantic, "_project", lambda *a, _p=semantic._project: calls.append(1) or _p(*a))
    for _ in range(2):
        kept = semantic.vote_point_labels(pts, depths, poses, K, iter(frames), 5, None, proj)
        assert np.array_equal(kept[0], whole[0]) and np.array_equal(kept[1], whole[1])
    assert len(calls) == len(poses)  # projected once, voted twice
    assert proj.matches(pts, [d.copy() for d in depths], poses.copy(), K, None)
    moved = poses.copy()
    moved[0, 0, 3] += 0.01
    assert not proj.matches(pts, depths, moved, K, None) and not proj.matches(pts, depths, poses, K, 0.005)
