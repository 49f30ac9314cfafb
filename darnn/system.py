"""The whole system (the paper's Fig. 1): a network's per-frame labels fused into a KinectFusion map, one
scenegen video at a time, evaluated and exported (``darnn-bench fuse``). It joins ``darnn.train``'s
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
from scenegen.dataset import Dataset
from scenegen.errors import UserError

from .association import carry
from .data import load_sample
from .allocator import retain_freed_memory
from .device import pick_device
from .metrics import ConfusionMatrix
from .models.backbone import file_sha256
from .inference import recurrent_step
from .train import RECURRENT, load_checkpoint
from .kinfu.fusion import KinectFusion, KinFuConfig
from .kinfu.semantic import point_labels, precision_recall, sample_surface_points, scene_centre, semantic_mesh, visible
from .kinfu.trajectory import ate, rpe, write_tum

ASSOCIATIONS = ("frames", "map")


class _Labeller:
    """Class probabilities (C, H, W) per frame: one-hot ground truth, or a network (recurrent ones carry
    their states by data association with the poses KinectFusion uses, between frames or through the map)."""

    def __init__(self, source: str, ds: Dataset, association: str, device: torch.device):
        self.source, self.ds, self.association = source, ds, association
        self.model = self.cfg = None
        if source not in ("gt", "none"):
            self.model, self.cfg = load_checkpoint(source, str(device))
            self.device = next(self.model.parameters()).device
            self.K = torch.as_tensor(ds.K, dtype=torch.float32, device=self.device)
        self.h = self.w = self.prev = None

    @torch.no_grad()
    def __call__(self, scene, index: int, pose: torch.Tensor, kf: KinectFusion) -> torch.Tensor | None:
        if self.source == "none":
            return None
        if self.source == "gt":
            label = torch.from_numpy(scene.image(index, "label").astype(np.int64))
            one_hot = torch.zeros((len(self.ds.classes), *label.shape))
            return one_hot.scatter_(0, label[None], 1.0)  # (C, H, W); 3 ms at 640x480 against one_hot + permute 11 ms
        s = dataclasses.replace(load_sample(self.ds, scene, index, self.cfg.input), pose=pose.double().cpu())
        if self.cfg.model not in RECURRENT:
            logits = self.model(s.x[None].to(self.device))
        elif self.association == "frames" or self.prev is None:
            logits, self.h, self.w, _ = recurrent_step(self.model, s, self.prev, self.h, self.w, self.K, self.device)
        else:  # through the map: frame t+1 back-projected with its pose, tested against the map seen from t
            a = kf.map_association(s.depth, s.pose, grid=self.model.pad_shape(*s.depth.shape))
            self.h, self.w = carry(a, self.h, self.w)
            logits, self.h, self.w = self.model.step(s.x[None].to(self.device), self.h, self.w)
        self.prev = s
        return torch.softmax(logits[0], 0).cpu()


WARMUP_FRAMES = 2  # frames left out of frames/s: they compile the fused kernels


def fuse_scene(data: Path | str, scene_name: str, out: Path | str, cfg: KinFuConfig | None = None,
               labels: str = "gt", association: str = "frames", device: str = "auto", progress: bool = True,
               point_spacing: float = 0.005, box_from_scene: bool = True) -> dict:
    """Fuse one video; ``box_from_scene``: centre the volume on the scene's extent unless cfg names a
    centre (otherwise KinectFusion centres it on the first frame's points)."""
    cfg = cfg or KinFuConfig()
    if association not in ASSOCIATIONS:
        raise UserError(f"unknown association {association!r}; expected frames or map")
    try:
        cfg.validate()
    except ValueError as e:
        raise UserError(str(e)) from None
    ds = Dataset(data)
    if scene_name not in ds.scene_names():
        raise UserError(f"{data} has no scene {scene_name!r} (it has {', '.join(ds.scene_names()[:4])}, ...)")
    if labels not in ("gt", "none") and not Path(labels).is_file():
        raise UserError(f"--labels must be gt, none or a checkpoint file; {labels} is none of these")
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(f"cannot write to {out}: {e.strerror}") from None
    dev = pick_device(device)
    if dev.type == "cpu":
        retain_freed_memory()  # per-frame temporaries would page-fault anew (darnn.allocator)
    scene = ds.scene(scene_name)
    meshes = ds.scene_meshes(scene_name)
    if cfg.box_centre is None and box_from_scene:  # the scene's extent (what "sized for the table-top scene" rests on)
        cfg = dataclasses.replace(cfg, box_centre=scene_centre(meshes))
    classes = ds.classes
    kf = KinectFusion(cfg, ds.K, ds.height, ds.width, len(classes) if labels != "none" else 0, dev)
    labeller = _Labeller(labels, ds, association, dev)
    stage = {"preprocess": 0.0, "track": 0.0, "network": 0.0, "integrate": 0.0, "raycast": 0.0}
    # The first frames compile the fused kernels (darnn.compiled): frames/s are those of the frames after them.
    warmup = WARMUP_FRAMES if len(scene) > WARMUP_FRAMES else 0
    t_start = t_steady = time.perf_counter()
    depths = []
    for i in tqdm(range(len(scene)), desc=f"fuse {scene_name} ({cfg.poses} poses)", disable=not progress):
        if i == warmup:
            t_steady = time.perf_counter()
            stage = dict.fromkeys(stage, 0.0)
        depth = scene.depth(i)  # the depth pass alone: the labeller reads what it needs
        depths.append(depth)
        res = kf.track(torch.from_numpy(depth), torch.from_numpy(scene.poses[i]))
        t0 = time.perf_counter()
        probs = labeller(scene, i, res.pose, kf)
        stage["network"] += time.perf_counter() - t0
        kf.fuse(probs)
        for k, v in res.seconds.items():
            stage[k] += v
    end = time.perf_counter()
    total, steady = end - t_start, end - t_steady
    n = len(scene) - warmup  # frames timed for frames/s
    est = torch.stack(kf.poses).double().cpu().numpy()
    write_tum(out / "trajectory.txt", est)
    box_lo = kf.volume.origin.cpu().numpy()
    stats = {
        "box": {"min": box_lo.tolist(), "max": kf.volume.extent.cpu().numpy().tolist()},
        "scene": scene_name, "frames": len(scene), "poses": cfg.poses, "labels": labels, "association": association,
        "device": str(dev), "lost_frames": kf.lost,
        "seconds": total, "warmup_frames": warmup, "fps": n / steady if steady else 0.0,
        "stage_seconds": stage, "stage_fps": {k: (n / v if v > 0 else None) for k, v in stage.items()},
        "ate": ate(est, scene.poses), "rpe": rpe(est, scene.poses),
        "map_bytes": kf.volume.nbytes, "peak_rss_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
    }
    if labels not in ("gt", "none"):  # which network labelled the map (a path alone can be retrained over)
        stats["labels_sha256"] = file_sha256(Path(labels))
    if labels != "none":
        stats["map_labels_2d"] = _map_iou(kf, scene, est, ds, depths)
        stats["points_3d"] = _points(ds, meshes, kf, depths, scene.poses, point_spacing)
    colours = np.asarray([c["color"] for c in classes], dtype=np.uint8)
    mesh = semantic_mesh(kf.volume, colours if labels != "none" else None)
    tmp = out / ".map.ply.tmp"
    mesh.export(tmp, file_type="ply")
    tmp.replace(out / "map.ply")
    fmt.write_json_atomic(out / "fuse_config.json", dataclasses.asdict(cfg))
    fmt.write_json_atomic(out / "stats.json", stats)
    return stats


def _map_iou(kf: KinectFusion, scene, poses: np.ndarray, ds: Dataset, depths: list[np.ndarray]) -> dict:
    """2D labels read from the final map for every frame (with the poses the map was built with) against
    the label pass, over the pixels with depth; pixels the map has no label for count as background
    (reported as ``unlabelled_fraction``)."""
    cm = ConfusionMatrix(len(ds.classes))
    for i, (pose, depth) in enumerate(zip(poses, depths)):  # the depths fusion read: (H, W) metres
        lab = kf.volume.labels_for_frame(torch.from_numpy(depth), kf.K, torch.from_numpy(pose).float())
        cm.update(scene.image(i, "label"), lab.clamp_min(0).cpu().numpy(), mask=depth > 0)
    # only pixels with depth are scored, where the truth is never background: its IoU is left out
    iou = {c["name"]: (None if np.isnan(v) or c["id"] == 0 else float(v)) for c, v in zip(ds.classes, cm.iou())}
    present = [v for v in iou.values() if v is not None]
    return {"per_class_iou": iou, "mean_iou": float(np.mean(present)) if present else float("nan"),
            "pixel_accuracy": cm.pixel_accuracy(),
            "unlabelled_fraction": float(cm.matrix[:, 0].sum() / max(cm.matrix.sum(), 1))}


def _points(ds: Dataset, meshes, kf: KinectFusion, depths, poses, spacing: float) -> dict:
    """3D point precision and recall per class (the paper's Table 4) of the final map."""
    pts, truth = sample_surface_points([(o.class_id, m) for o, m in meshes], spacing)
    seen = visible(pts, depths, poses, ds.K)
    pred = point_labels(kf.volume, pts[seen])
    present = sorted(set(truth[seen].tolist()))
    pr = precision_recall(truth[seen], pred, present)
    names = {c["id"]: c["name"] for c in ds.classes}
    return {"sampled": int(len(pts)), "visible": int(seen.sum()), "unlabelled": int((pred < 0).sum()),
            "per_class": {names[c]: v for c, v in pr.items()}}
