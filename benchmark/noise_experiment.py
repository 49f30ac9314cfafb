"""``darnn-bench run --experiment noise``: the sim-to-real table. FCN and DA-RNN on Depth trained on the clean
renders and on their sensor-noise twin (the same scenes rendered with ``--depth-noise``, the preset's
``noise_model``; the noise has its own random stream, so only the depth differs), each tested on clean and
on noisy test videos; DA-RNN's margin over FCN with and without noise and the change between them, with
paired bootstrap intervals over the test videos (the twins' videos are the same scenes); KinectFusion's
ATE on clean and on noisy depth, and Open3D's on the noisy depth where Open3D is installed."""
from __future__ import annotations

import dataclasses
import importlib.util
from pathlib import Path

import numpy as np

from scenegen import format as fmt
from scenegen.config import GeneratorConfig
from scenegen.errors import UserError
from scenegen.layouts import open_dataset

from darnn import distributed
from darnn.evaluate import evaluate_variants
from darnn.inference import Variant
from darnn.metrics import contrast_bootstrap

INPUT = "depth"
MODELS = ("fcn", "darnn")
SOURCES = ("clean", "noisy")


def twin_path(cfg) -> Path:
    """Where the noisy twin of the run's dataset lives: beside it, named after the noise model."""
    return cfg.data.parent / f"{cfg.data.name}-{cfg.preset.noise_model}"


def ensure_twin(cfg, progress: bool) -> Path:
    """The run's (rendered) dataset rendered again with the preset's depth noise: the same recipe and seed."""
    from scenegen import gl
    from scenegen.generate import default_workers, render_dataset

    header = cfg.data / fmt.DATASET_FILE
    rec = fmt.read_json(header) if header.is_file() else {}
    if "config" not in rec or "assets" not in rec:
        raise UserError(f"--experiment noise renders a noisy twin of a rendered dataset; {cfg.data} was not "
                        f"rendered by scenegen (its sensor noise is its own)")
    gen = GeneratorConfig.from_dict(rec["config"])
    if gen.render.depth_noise != "none":
        raise UserError(f"{cfg.data} already has {gen.render.depth_noise} noise; --experiment noise needs the clean renders")
    gen = dataclasses.replace(gen, render=dataclasses.replace(gen.render, depth_noise=cfg.preset.noise_model))
    out = twin_path(cfg)
    if not (out / fmt.DATASET_FILE).is_file():
        print(f"{out}: rendering the noisy twin of {cfg.data} ({cfg.preset.noise_model} depth)")
        render_dataset(gen, out, gl.resolve("auto"), default_workers(), progress)
    return out


def _per_seed(ev: dict) -> dict:
    """An evaluation in the form of a cell's summary: ``scene_confusion_matrices`` a list with one {scene: matrix}
    per seed."""
    m = ev["scene_confusion_matrices"]
    return ev if isinstance(m, list) else {**ev, "scene_confusion_matrices": [m]}


def run_noise(cfg, progress: bool) -> dict:
    """Train (or load) the four cells and evaluate each on both test sets; the comparisons and KinectFusion's ATE."""
    from .experiments import fcn_checkpoint, run_cell, test_scenes, video_matrices

    twin = ensure_twin(cfg, progress)
    # the noisy twin's cells without the start ablation: the sim-to-real table compares the preset's own start
    bare = dataclasses.replace(cfg.preset, paper_start_inputs=(), fcn_start_inputs=())
    cfgs = {"clean": cfg, "noisy": dataclasses.replace(cfg, data=twin, tag="noisy", preset=bare)}
    ds = {k: open_dataset(c.spec) for k, c in cfgs.items()}
    scenes = test_scenes(cfg, ds["clean"])
    if test_scenes(cfgs["noisy"], ds["noisy"]) != scenes:
        raise UserError(f"{twin} does not hold the same test videos as {cfg.data}; remove it to render it again")
    cells = {k: {m: run_cell(c, ds[k], m, INPUT, progress) for m in MODELS} for k, c in cfgs.items()}
    if not distributed.world_from_env().main:  # the other ranks helped train; the rest is rank 0's
        return {}
    evals = {}
    for train in SOURCES:
        for test in SOURCES:
            key = f"{train}->{test}"
            if train == test:  # the cell's own test evaluation
                evals[key] = {m: cells[train][m]["eval"] for m in MODELS}
                continue
            out = {}
            for m in MODELS:
                ckpt = (fcn_checkpoint(cfgs[train], INPUT, cfg.seed) if m == "fcn" else
                        cfgs[train].out / "train" / cfgs[train].cell_name(m, INPUT) / f"seed{cfg.seed}" / "checkpoint.pt")
                out[m] = evaluate_variants(ckpt, ds[test], {"eval": Variant()}, "test", cfg.device, progress,
                                           scenes)["eval"]
            evals[key] = out
    # per-video matrices (seeds, videos, n, n): a cell's summary holds one dict per seed, an evaluation one dict
    mats = {k: {m: np.asarray(video_matrices(_per_seed(e[m]), scenes)) for m in MODELS} for k, e in evals.items()}
    comps = {key: contrast_bootstrap([(1, mats[key]["darnn"]), (-1, mats[key]["fcn"])]) for key in mats}
    comps["margin-noisy-minus-clean"] = contrast_bootstrap(
        [(1, mats["noisy->noisy"]["darnn"]), (-1, mats["noisy->noisy"]["fcn"]),
         (-1, mats["clean->clean"]["darnn"]), (1, mats["clean->clean"]["fcn"])])
    for m in MODELS:  # what the noise costs a network trained clean, and what training on it gives back
        comps[f"{m}-noisy-test-clean-train"] = contrast_bootstrap([(1, mats["clean->noisy"][m]), (-1, mats["clean->clean"][m])])
        comps[f"{m}-noisy-train-on-noisy-test"] = contrast_bootstrap([(1, mats["noisy->noisy"][m]), (-1, mats["clean->noisy"][m])])
    return {"model": cfg.preset.noise_model, "twin": str(twin), "test_scenes": scenes,
            "mean_iou": {k: {m: e[m]["mean_iou"] for m in MODELS} for k, e in evals.items()},
            "comparisons": comps, "kinfu": kinfu_on_noise(cfg, ds, scenes[:cfg.preset.noise_kinfu_scenes], progress)}


def kinfu_on_noise(cfg, ds: dict, scenes: list[str], progress: bool) -> dict:
    """ATE RMSE of KinectFusion (icp) on clean and noisy depth of the same videos, and Open3D's on the noisy
    depth where it is installed (its tensor SLAM pipeline, the same voxel size and depth range)."""
    from darnn.kinfu.trajectory import ate

    from .experiments import track_video
    from .speed.kinfu_vs_open3d import KinfuBenchConfig, _open3d

    has_o3d = importlib.util.find_spec("open3d") is not None
    out = {}
    for name in scenes:
        row = {f"ours_{src}": ate(track_video(cfg, d, name), d.scene(name).poses)["rmse"] for src, d in ds.items()}
        if has_o3d:
            scene = ds["noisy"].scene(name)
            raw = [fmt.encode_depth(scene.depth(i)) for i in range(len(scene))]
            colors = [np.ascontiguousarray(scene.color(i)) for i in range(len(scene))]
            o3d = _open3d(raw, colors, scene.poses, ds["noisy"].K, KinfuBenchConfig(voxel_size=cfg.preset.voxel_size))
            row["open3d_noisy"] = o3d["ate"]["rmse"]
        out[name] = row
    return out
