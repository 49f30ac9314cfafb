"""``darnn-bench run``: the paper's experiments on scenegen data, cell by cell, resumable.

A cell is one (model, input): trained (resuming from its checkpoint), evaluated on the test split with
predictions saved, and recorded in ``cells/<model>-<input>.json``; finished cells are kept, so an
interrupted run continues where it stopped. ``results.json`` gathers every cell, the mapping and
ablation figures, the preset, seed, package versions and git revision; ``benchmark.tables`` turns it
into the tables, plots and report.
"""
from __future__ import annotations

import dataclasses
import importlib.metadata
import os
import resource
import subprocess
import time
from pathlib import Path

import torch
from tqdm import tqdm

from scenegen import format as fmt
from scenegen import gl
from scenegen.config import GeneratorConfig, RenderConfig
from scenegen.dataset import Dataset, DatasetError
from scenegen.errors import UserError
from scenegen.generate import default_workers, render_dataset

from darnn.device import pick_device
from darnn.evaluate import evaluate
from darnn.inputs import MODALITIES
from darnn.train import TrainConfig, train

from .presets import Preset

EXPERIMENTS = ("inputs", "architectures", "mapping", "all")
ROOT = Path(__file__).resolve().parents[1]


@dataclasses.dataclass
class RunConfig:
    preset: Preset
    inputs: tuple[str, ...] = ("depth",)
    experiment: str = "inputs"
    data: Path = Path("data/cpu")
    out: Path = Path("results/cpu")
    seed: int = 0
    device: str = "auto"


def cells_for(cfg: RunConfig) -> list[tuple[str, str]]:
    """(model, input) cells an experiment needs, in table order."""
    cells = []
    if cfg.experiment in ("inputs", "all"):
        cells += [(m, i) for m in ("fcn", "darnn") for i in cfg.inputs]
    if cfg.experiment in ("architectures", "all"):
        cells += [(m, "rgb") for m in ("fcn8s", "fcn", "gru", "darnn")]
    if cfg.experiment in ("mapping", "all"):
        cells += [("darnn", "rgbd")]
    seen, out = set(), []
    for c in cells:
        if c not in seen:
            seen.add(c)
            out.append(c)
    return out


def ensure_data(cfg: RunConfig, progress: bool) -> Dataset:
    """The dataset at ``cfg.data``; rendered at the preset's size first when the folder does not exist."""
    p = cfg.preset
    if not cfg.data.exists():
        print(f"{cfg.data} does not exist: rendering {p.scenes} scenes x {p.frames} frames at {p.width}x{p.height} "
              f"(preset {p.name}) with scenegen")
        gen = GeneratorConfig(scenes=p.scenes, frames=p.frames, seed=cfg.seed,
                              render=RenderConfig(width=p.width, height=p.height))
        render_dataset(gen, cfg.data, gl.resolve("auto"), default_workers(), progress=progress)
    try:
        ds = Dataset(cfg.data)
        if not ds.scene_names("train") or not ds.scene_names("test"):
            raise DatasetError(f"{cfg.data} needs scenes in both the train and the test split")
    except (KeyError, TypeError, ValueError) as e:
        raise UserError(f"{cfg.data} is not a usable dataset: {e}") from None
    return ds


def train_config(cfg: RunConfig, model: str, inp: str) -> TrainConfig:
    p = cfg.preset
    it = p.iterations[model]
    return TrainConfig(model=model, input=inp, width=p.vgg_width, dim=p.dim, iterations=it, lr=p.lr,
                       lr_step=max(1, int(it * p.lr_step_fraction)), checkpoint_every=min(p.checkpoint_every, it),
                       jitter=p.jitter, seed=cfg.seed, device=cfg.device)


def test_scenes(cfg: RunConfig, ds: Dataset) -> list[str]:
    names = ds.scene_names("test")
    return names[:cfg.preset.test_scenes] if cfg.preset.test_scenes else names


def run_cell(cfg: RunConfig, ds: Dataset, model: str, inp: str, progress: bool) -> dict:
    """Train and evaluate one cell (or load it when finished)."""
    name = f"{model}-{inp}"
    record = cfg.out / "cells" / f"{name}.json"
    if record.is_file():
        return fmt.read_json(record)
    tc = train_config(cfg, model, inp)
    work = cfg.out / "train" / name
    tr = train(tc, cfg.data, work, resume=True, progress=progress)
    scenes = test_scenes(cfg, ds)
    ev = evaluate(work / "checkpoint.pt", cfg.data, None, "test", True, cfg.device, progress, scenes=scenes,
                  prediction_dir=cfg.out / "predictions" / name)
    cell = {"model": model, "input": inp, "train_config": dataclasses.asdict(tc),
            "train": {"seconds": tr["seconds"], "frames_per_second": tr["frames_per_second"],
                      "losses": tr["losses"]},
            "eval": {k: v for k, v in ev.items() if k != "confusion_matrix"},
            "confusion_matrix": ev["confusion_matrix"], "test_scenes": scenes}
    if model in ("darnn", "gru"):  # ablation: the same network without data association
        ab = evaluate(work / "checkpoint.pt", cfg.data, None, "test", False, cfg.device, progress,
                      carry_states=False, scenes=scenes)
        cell["no_association"] = {k: ab[k] for k in ("per_class_iou", "mean_iou", "frames_per_second")}
    record.parent.mkdir(parents=True, exist_ok=True)
    fmt.write_json_atomic(record, cell)
    return cell


def icp_trajectories(cfg: RunConfig, ds: Dataset, progress: bool) -> dict:
    """KinectFusion (icp) poses of the test videos, computed once and kept in ``kinfu/<scene>.txt``."""
    from darnn.kinfu import KinectFusion, KinFuConfig, VolumeConfig
    from darnn.kinfu.semantic import scene_centre
    from darnn.kinfu.trajectory import ate, read_tum, write_tum

    out, stats = {}, {}
    for name in tqdm(test_scenes(cfg, ds), desc="kinfu poses", disable=not progress):
        path = cfg.out / "kinfu" / f"{name}.txt"
        scene = ds.scene(name)
        if not path.is_file():
            kc = KinFuConfig(volume=VolumeConfig(cfg.preset.voxel_size, cfg.preset.volume_dims),
                             box_centre=scene_centre(ds.scene_meshes(name)))
            kf = KinectFusion(kc, ds.K, ds.height, ds.width, device=pick_device(cfg.device))
            for i in range(len(scene)):
                f = scene.frame(i)
                kf.process(torch.from_numpy(f.depth), torch.from_numpy(f.pose))
            path.parent.mkdir(parents=True, exist_ok=True)
            write_tum(path, torch.stack(kf.poses).double().cpu().numpy())
        out[name] = read_tum(path)[1]
        stats[name] = ate(out[name], scene.poses)["rmse"]
    return {"poses": out, "ate_rmse": stats}


def run_mapping(cfg: RunConfig, ds: Dataset, progress: bool) -> dict:
    """DA-RNN RGB-D labels fused into KinectFusion maps of test videos, with gt and icp poses (Table 4)."""
    from darnn.kinfu import KinFuConfig, VolumeConfig
    from darnn.kinfu.run import fuse_scene

    ckpt = cfg.out / "train" / "darnn-rgbd" / "checkpoint.pt"
    result = {}
    for poses in ("gt", "icp"):
        for name in test_scenes(cfg, ds)[:cfg.preset.mapping_scenes]:
            out = cfg.out / "mapping" / poses / name
            if not (out / "stats.json").is_file():
                kc = KinFuConfig(volume=VolumeConfig(cfg.preset.voxel_size, cfg.preset.volume_dims), poses=poses)
                fuse_scene(cfg.data, name, out, kc, str(ckpt), "frames", cfg.device, progress)
            result.setdefault(poses, {})[name] = fmt.read_json(out / "stats.json")
    return result


def versions() -> dict:
    out = {}
    for pkg in ("torch", "numpy", "scipy", "trimesh", "pyrender2", "scikit-image", "matplotlib", "darnn-toolkit"):
        try:
            out[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            pass
    return out


def git_revision() -> str | None:
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True, timeout=10)
        dirty = subprocess.run(["git", "status", "--porcelain"], cwd=ROOT, capture_output=True, text=True, timeout=10)
        return rev.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "") if rev.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        return None


def check_out(out: Path) -> None:
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / f".write-test-{os.getpid()}"
        probe.write_text("")
        probe.unlink()
    except OSError as e:
        raise UserError(f"--out {out} is not writable: {e.strerror or e}") from None


def run(cfg: RunConfig, progress: bool = True) -> dict:
    for i in cfg.inputs:
        if i not in MODALITIES:
            raise UserError(f"unknown --input {i!r}; expected one of {', '.join(MODALITIES)} or all")
    if cfg.experiment not in EXPERIMENTS:
        raise UserError(f"unknown --experiment {cfg.experiment!r}; expected one of {', '.join(EXPERIMENTS)}")
    check_out(cfg.out)
    t0 = time.perf_counter()
    ds = ensure_data(cfg, progress)
    results_path = cfg.out / "results.json"
    results = fmt.read_json(results_path) if results_path.is_file() else {}
    cells = results.get("cells", {})
    for model, inp in cells_for(cfg):
        cells[f"{model}-{inp}"] = run_cell(cfg, ds, model, inp, progress)
    recurrent = [k for k, c in cells.items() if c["model"] == "darnn"]
    icp = None
    if recurrent:  # ablation: association from KinectFusion's poses instead of the dataset's
        icp = icp_trajectories(cfg, ds, progress)
        for key in recurrent:
            c = cells[key]
            if "icp_poses" not in c:
                ev = evaluate(cfg.out / "train" / key / "checkpoint.pt", cfg.data, None, "test", False, cfg.device,
                              progress, poses=icp["poses"], scenes=test_scenes(cfg, ds))
                c["icp_poses"] = {k: ev[k] for k in ("per_class_iou", "mean_iou", "association") if k in ev}
                fmt.write_json_atomic(cfg.out / "cells" / f"{key}.json", c)
    mapping = results.get("mapping", {})
    if cfg.experiment in ("mapping", "all"):
        mapping = run_mapping(cfg, ds, progress)
    results = {
        "preset": cfg.preset.to_dict(), "seed": cfg.seed, "data": str(cfg.data), "device": str(pick_device(cfg.device)),
        "torch_threads": torch.get_num_threads(), "versions": versions(), "git_revision": git_revision(),
        "classes": [c["name"] for c in ds.classes], "cells": cells, "mapping": mapping,
        "kinfu_ate_rmse": icp["ate_rmse"] if icp else results.get("kinfu_ate_rmse", {}),
        "peak_rss_bytes": max(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024, results.get("peak_rss_bytes", 0)),
        "seconds_this_call": time.perf_counter() - t0,
    }
    fmt.write_json_atomic(results_path, results)
    fmt.write_json_atomic(cfg.out / "run_config.json", {"preset": cfg.preset.to_dict(), "inputs": list(cfg.inputs),
                                                        "experiment": cfg.experiment, "data": str(cfg.data),
                                                        "seed": cfg.seed, "device": cfg.device})
    return results
