"""The whole system (the paper's Fig. 1): a network's per-frame labels fused into a KinectFusion map, one
video of any dataset layout at a time, evaluated and exported (``darnn-bench fuse``). It joins ``darnn.train``'s
networks with ``darnn.kinfu``'s geometry, so it sits above both.

Writes ``trajectory.txt`` (TUM), ``map.ply`` (the semantic mesh), ``stats.json`` (fps per stage, ATE and
RPE against the dataset's poses, lost frames, memory, 2D label IoU from the map, 3D point precision and
recall) and ``fuse_config.json`` into ``out``.
"""
from __future__ import annotations

import dataclasses
import resource
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from scenegen import format as fmt
from scenegen.allocator import retain_freed_memory
from scenegen.dataset import Dataset
from scenegen.errors import UserError
from scenegen.layouts import open_dataset
from scenegen.layouts.views import FrameStep

from .association import carry
from .data import load_sample
from .device import autocast, cached_casts, inference_precision, pick_device
from .metrics import ConfusionMatrix
from .models.backbone import file_sha256
from .inference import carry_states, frame_logits
from .train import RECURRENT, check_classes, load_checkpoint
from .kinfu.fusion import KinectFusion, KinFuConfig
from .kinfu.semantic import Projections, point_labels, precision_recall, semantic_mesh, visible, vote_point_labels
from .kinfu.trajectory import ate, rpe, write_tum

ASSOCIATIONS = ("frames", "map")


POINT_METHODS = ("map", "vote")


@dataclasses.dataclass
class PointsConfig:
    """How the 3D point table (the paper's Table 4) labels the dataset's reference points
    (``Dataset.reference_points``: a rendered scene's mesh surfaces, RGB-D Scenes v2's labelled cloud).

    method "map": each point visible in some frame (``tolerance``) takes the map's label at the point;
    "vote": the paper's procedure, each point projected into every frame with the dataset's poses, visible
    where it falls in the image and the frame's depth is within ``tolerance`` of its own (None: 1 cm + 1%
    of the depth, for sensor noise), labelled by the most frequent of the map's labels rendered into those
    frames with the map's own poses."""

    method: str = "map"
    spacing: float = 0.005  # metres between points sampled on meshes
    tolerance: float | None = 0.005  # metres; None: scenegen.layouts.cloud.depth_tolerance

    def validate(self) -> None:
        if self.method not in POINT_METHODS:
            raise UserError(f"unknown 3D point method {self.method!r}; expected map or vote")


class _Labeller:
    """Per frame, the ground truth's class ids (H, W) or a network's class probabilities (C, H, W) (recurrent
    ones carry their states by data association with the poses KinectFusion uses, between frames or through
    the map)."""

    def __init__(self, source: str, ds: Dataset, association: str, device: torch.device, every: int = 1,
                 precision: str | None = None):
        self.source, self.ds, self.association, self.every = source, ds, association, every
        self.association_seconds = 0.0
        self.model = self.cfg = self.precision = None
        self.classes = ds.classes if source == "gt" else []
        if source not in ("gt", "none"):
            self.model, self.cfg = load_checkpoint(source, str(device))
            if ds.has_labels:
                check_classes(self.model, ds.classes, str(ds.root))
                self.classes = ds.classes
            else:  # a dataset without labels (TUM): the classes are the network's
                self.classes = self.model.class_list or _generic_classes(self.model.num_classes)
            self.device = next(self.model.parameters()).device
            self.K = torch.as_tensor(ds.K, dtype=torch.float32, device=self.device)
            self.precision = inference_precision(precision, self.cfg.precision, self.device)  # as evaluate
        self.h = self.w = self.prev = None

    @torch.no_grad()
    def __call__(self, scene, index: int, pose: torch.Tensor, kf: KinectFusion) -> torch.Tensor | None:
        if self.source == "none" or index % self.every:  # between labelled frames the map carries the labels
            return None
        if self.source == "gt":
            # class ids (H, W): label fusion makes their one-hot rows as it reads them (an unlabelled pixel,
            # IGNORE, fuses all zeros), where a one-hot image took 3 ms of a 640x480 frame
            return torch.from_numpy(scene.label(index).astype(np.int64))
        s = dataclasses.replace(load_sample(self.ds, scene, index, self.cfg.input), pose=pose.double().cpu())
        if self.cfg.model not in RECURRENT:
            logits = frame_logits(self.model, s, self.device, self.precision)
        else:  # states carried from the last labelled frame, between frames or through the map, then the step
            t0, cast = time.perf_counter(), 0.0
            if self.association == "frames" or self.prev is None:
                self.h, self.w, _ = carry_states(self.model, s, self.prev, self.h, self.w, self.K, self.device)
            else:  # frame t+1 back-projected with its pose, tested against the map seen from t (the last
                # labelled frame: the states are on its pixels, and frames between may have been fused)
                cast0 = kf.cast_seconds
                a = kf.map_association(s.depth, s.pose, grid=self.model.pad_shape(*s.depth.shape),
                                       prev_pose=self.prev.pose if self.every > 1 else None)
                cast = kf.cast_seconds - cast0  # the map's raycast, when this read it first: the raycast stage's
                self.h, self.w = carry(a, self.h, self.w)
            self.association_seconds += time.perf_counter() - t0 - cast
            with autocast(self.device, self.precision):  # the DA-RU update leaves autocast (RecurrentFCN.step)
                logits, self.h, self.w = self.model.step(s.x[None].to(self.device), self.h, self.w)
        self.prev = s
        return torch.softmax(logits[0].float(), 0).cpu()


def _generic_classes(n: int) -> list[dict]:
    """Names and colours for a network that did not record its classes."""
    rng = np.random.default_rng(0)
    return [{"id": i, "name": "background" if i == 0 else f"class_{i}",
             "color": [0, 0, 0] if i == 0 else [int(v) for v in rng.integers(40, 256, 3)]} for i in range(n)]


WARMUP_FRAMES = 2  # frames left out of frames/s: they compile the fused kernels


def fuse_scene(data, scene_name: str | None, out: Path | str, cfg: KinFuConfig | None = None,
               labels: str = "gt", association: str = "frames", device: str = "auto", progress: bool = True,
               points: PointsConfig | None = None, box_from_scene: bool = True, label_every: int = 1,
               precision: str | None = None, point_cache: dict | None = None, frame_step: int = 1) -> dict:
    """Fuse one video of ``data`` (a folder in any layout, a ``scenegen.layouts.DataSpec`` or a Dataset);
    ``scene_name`` None: the dataset's one video. ``labels``: gt (the label pass), none (geometry only) or a
    checkpoint (its classes label the map; a dataset with labels must have the same ones).
    ``box_from_scene``: centre the volume on the scene's extent where the dataset knows it, unless cfg names
    a centre (otherwise KinectFusion centres it on the first frame's points). ``label_every`` K: the labels
    (network or ground truth) of every K-th frame only; the map carries them between, and a recurrent
    network's states are carried from the last labelled frame. ``precision`` (auto, fp32, bf16) the
    network's; None: the one it was trained at, as ``evaluate`` does. ``point_cache``: a dict kept across
    calls on the same video (Table 4's maps of it): its reference points and their projections into its
    frames are made once (a call on another video starts it afresh). ``frame_step`` N: the map is made
    of every N-th frame (0, N, 2N, ...: they are integrated, labelled and scored); with icp poses
    KinectFusion tracks the frames between too, without integrating them, since a handheld video tracked
    every N-th frame only loses track (``frames`` in the stats: the mapped ones; ``tracked_frames``: all
    that were tracked; ``lost_frames``: the video's frame numbers)."""
    cfg = cfg or KinFuConfig()
    points = points or PointsConfig()
    if association not in ASSOCIATIONS:
        raise UserError(f"unknown association {association!r}; expected frames or map")
    try:
        cfg.validate()
    except ValueError as e:
        raise UserError(str(e)) from None
    points.validate()
    if label_every < 1 or frame_step < 1:
        raise UserError(f"--label-every and --frame-step must be >= 1, got {label_every} and {frame_step}")
    video = open_dataset(data)  # every frame: what tracking reads
    ds = FrameStep(video, frame_step) if frame_step > 1 else video  # the frames the map is made of
    if scene_name is None:
        names = ds.scene_names()
        if len(names) != 1:
            raise UserError(f"{ds.root} holds {len(names)} videos; name one with --scene ({', '.join(names[:4])}"
                            f"{', ...' if len(names) > 4 else ''})")
        scene_name = names[0]
    ds.require_scene(scene_name)
    if labels not in ("gt", "none") and not Path(labels).is_file():
        raise UserError(f"--labels must be gt, none or a checkpoint file; {labels} is none of these")
    if labels == "gt" and not ds.has_labels:
        raise UserError(f"{ds.root} ({ds.layout}) has no labels: fuse with --labels none (geometry only) or "
                        f"--labels CHECKPOINT (a trained network labels the map)")
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(f"cannot write to {out}: {e.strerror}") from None
    dev = pick_device(device)
    if dev.type == "cpu":
        retain_freed_memory(map_large=True)  # per-frame temporaries would page-fault anew (scenegen.allocator)
    scene, full = ds.scene(scene_name), video.scene(scene_name)
    known = np.isfinite(scene.poses).all(axis=(1, 2))
    if cfg.poses == "gt" and not known.all():
        raise UserError(f"{scene_name}: {int((~known).sum())} frames have no reference pose; fuse with --poses icp")
    if cfg.box_centre is None and box_from_scene:  # the scene's extent (what "sized for the table-top scene" rests on)
        extent = ds.scene_extent(scene_name)
        if extent is not None:
            cfg = dataclasses.replace(cfg, box_centre=tuple(float(v) for v in (extent[0] + extent[1]) / 2))
    labeller = _Labeller(labels, ds, association, dev, label_every, precision)
    classes = labeller.classes
    kf = KinectFusion(cfg, ds.K, ds.height, ds.width, len(classes) if labels != "none" else 0, dev)
    stage = {"preprocess": 0.0, "track": 0.0, "network": 0.0, "association": 0.0, "integrate": 0.0, "raycast": 0.0}
    # The first frames compile the fused kernels (darnn.compiled): frames/s are those of the frames after them.
    warmup = WARMUP_FRAMES if len(scene) > WARMUP_FRAMES else 0
    t_start = t_steady = time.perf_counter()
    depths, tracked = [], []  # the mapped frames' depths; the video's frame number of each pose in kf.poses
    with cached_casts():  # the network's bf16 weight copies made once for the video, not every frame
        for i in tqdm(range(len(scene)), desc=f"fuse {scene_name} ({cfg.poses} poses)", disable=not progress):
            if i == warmup:
                t_steady = time.perf_counter()
                stage = dict.fromkeys(stage, 0.0)
                labeller.association_seconds = 0.0
            if cfg.poses == "icp" and i:  # the frames since the last mapped one, tracked only
                for f in range((i - 1) * frame_step + 1, i * frame_step):
                    pose = full.poses[f]
                    known_f = torch.from_numpy(pose) if np.isfinite(pose).all() else None
                    kf.track(torch.from_numpy(full.depth(f)), known_f)
                    for k, v in kf.fuse(integrate=False).seconds.items():
                        stage[k] += v
                    tracked.append(f)
            depth = scene.depth(i)  # the depth pass alone: the labeller reads what it needs
            depths.append(depth)
            res = kf.track(torch.from_numpy(depth), torch.from_numpy(scene.poses[i]) if known[i] else None)
            t0, a0, c0 = time.perf_counter(), labeller.association_seconds, kf.cast_seconds
            probs = labeller(scene, i, res.pose, kf)
            stage["network"] += time.perf_counter() - t0 - (labeller.association_seconds - a0) - (kf.cast_seconds - c0)
            kf.fuse(probs)
            for k, v in res.seconds.items():
                stage[k] += v
            tracked.append(i * frame_step)
    end = time.perf_counter()
    stage["association"] = labeller.association_seconds
    total, steady = end - t_start, end - t_steady
    n = len(scene) - warmup  # frames timed for frames/s
    est = torch.stack([p for p, f in zip(kf.poses, tracked) if f % frame_step == 0]).double().cpu().numpy()
    write_tum(out / "trajectory.txt", est, scene.stamps)
    box_lo = kf.volume.origin.cpu().numpy()
    stats = {
        "box": {"min": box_lo.tolist(), "max": kf.volume.extent.cpu().numpy().tolist()},
        "scene": scene_name, "layout": ds.layout, "frames": len(scene), "poses": cfg.poses, "labels": labels,
        "association": association, "volume": cfg.volume.kind, "label_fusion": cfg.volume.label_fusion,
        "label_every": label_every, "precision": labeller.precision,
        "frame_step": frame_step, "tracked_frames": len(tracked),
        "device": str(dev), "lost_frames": [tracked[k] for k in kf.lost],  # the video's frame numbers
        "seconds": total, "warmup_frames": warmup, "fps": n / steady if steady else 0.0,
        "stage_seconds": stage, "stage_fps": {k: (n / v if v > 0 else None) for k, v in stage.items()},
        "reference_poses": int(known.sum()),
        "ate": ate(est, scene.poses) if known.sum() >= 3 else None,
        "rpe": rpe(est, scene.poses) if known.sum() >= 2 else None,
        "map_bytes": kf.volume.nbytes, "peak_rss_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
    }
    if labels not in ("gt", "none"):  # which network labelled the map (a path alone can be retrained over)
        stats["labels_sha256"] = file_sha256(Path(labels))
    if labels != "none":
        stats["classes"] = [c["name"] for c in classes]
        if ds.has_labels:
            stats["map_labels_2d"] = _map_iou(kf, scene, est, classes, depths)
        key = ("reference", str(ds.root), scene_name, points.spacing)
        ref = point_cache.get(key) if point_cache is not None else None
        if ref is None:
            ref = ds.reference_points(scene_name, points.spacing)
            if point_cache is not None:
                point_cache.clear()  # one video's at a time
                point_cache[key] = ref
        if ref is not None:
            stats["points_3d"] = _points(ref, kf, depths, scene.poses, est, ds.K, classes, points, point_cache)
    colours = np.asarray([c["color"] for c in classes], dtype=np.uint8) if classes else None
    mesh = semantic_mesh(kf.volume, colours if labels != "none" else None)
    tmp = out / ".map.ply.tmp"
    mesh.export(tmp, file_type="ply")
    tmp.replace(out / "map.ply")
    fmt.write_json_atomic(out / "fuse_config.json", {**dataclasses.asdict(cfg), "points": dataclasses.asdict(points)})
    fmt.write_json_atomic(out / "stats.json", stats)
    return stats


def _map_iou(kf: KinectFusion, scene, poses: np.ndarray, classes: list[dict], depths: list[np.ndarray]) -> dict:
    """2D labels read from the final map for every frame (with the poses the map was built with) against
    the label pass, over the pixels with depth (and a label); pixels the map has no label for count as
    background (reported as ``unlabelled_fraction``)."""
    cm = ConfusionMatrix(len(classes))
    for i, (pose, depth) in enumerate(zip(poses, depths)):  # the depths fusion read: (H, W) metres
        lab = kf.volume.labels_for_frame(torch.from_numpy(depth), kf.K, torch.from_numpy(pose).float())
        cm.update(scene.label(i), lab.clamp_min(0).cpu().numpy(), mask=depth > 0)
    # only pixels with depth are scored; rendered data has no background there, so its IoU is left out
    # where background never occurs in the truth
    truth = cm.matrix.sum(1)
    iou = {c["name"]: (None if np.isnan(v) or (c["id"] == 0 and truth[0] == 0) else float(v))
           for c, v in zip(classes, cm.iou())}
    present = [v for v in iou.values() if v is not None]
    return {"per_class_iou": iou, "mean_iou": float(np.mean(present)) if present else float("nan"),
            "pixel_accuracy": cm.pixel_accuracy(),
            "unlabelled_fraction": float(cm.matrix[:, 0].sum() / max(cm.matrix.sum(), 1))}


def _points(ref, kf: KinectFusion, depths, poses, est, K, classes: list[dict], cfg: PointsConfig,
            cache: dict | None = None) -> dict:
    """3D point precision and recall per class (the paper's Table 4) of the final map, at the dataset's
    reference points (``PointsConfig``). ``cache``: fuse_scene's ``point_cache`` (the points' projections
    into the dataset's frames kept for the video's next map)."""
    pts, truth = ref
    known = np.isfinite(poses).all(axis=(1, 2))
    ds_depths, ds_poses = [d for d, k in zip(depths, known) if k], poses[known]
    proj = None
    if cache is not None:
        proj = cache.get("projections")
        if proj is None or not proj.matches(pts, ds_depths, ds_poses, K, cfg.tolerance):
            proj = cache["projections"] = Projections(pts, ds_depths, ds_poses, K, cfg.tolerance)
    if cfg.method == "map":
        seen = visible(pts, ds_depths, ds_poses, K, cfg.tolerance, proj)
        pred = point_labels(kf.volume, pts[seen])
    else:
        frames = (kf.volume.labels_for_frame(torch.from_numpy(d), kf.K, torch.from_numpy(p).float()).cpu().numpy()
                  for d, p, k in zip(depths, est, known) if k)  # one frame at a time: a long video's would not fit
        seen, pred = vote_point_labels(pts, ds_depths, ds_poses, K, frames, len(classes), cfg.tolerance, proj)
        pred = pred[seen]
    present = sorted(set(truth[seen].tolist()))
    pr = precision_recall(truth[seen], pred, present)
    names = {c["id"]: c["name"] for c in classes}
    return {"method": cfg.method, "sampled": int(len(pts)), "visible": int(seen.sum()),
            "unlabelled": int((pred < 0).sum()), "per_class": {names[c]: v for c, v in pr.items()}}
