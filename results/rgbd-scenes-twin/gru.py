"""The GRU-RNN RGB cell of the same run (Table 1), through the run's own run_cell, with the run's settings:
part 1 has time for it and not for FCN-8s, and no experiment selects it alone."""
import dataclasses
from pathlib import Path

from benchmark.cli import parse_seeds
from benchmark.experiments import RunConfig, ensure_data, run_cell
from benchmark.presets import get_preset
from benchmark.provenance import git_revision
from darnn.device import pick_device
from darnn.inputs import MODALITIES
from scenegen.layouts import DataSpec

p = get_preset("rgbd-scenes", pick_device("auto").type)
spec = DataSpec.from_options(Path("/tmp/r26/v2"), None, None, None)
n_seeds, input_seeds = parse_seeds("1", MODALITIES)
cfg = RunConfig(p, MODALITIES, "all", Path(spec.path), Path("/tmp/r26/results"), 0, "auto", n_seeds, "fp32", None,
                batch=1, input_seeds=input_seeds, data_format=spec.format, intrinsics=spec.intrinsics,
                depth_scale=spec.depth_scale)
cfg = dataclasses.replace(cfg, revision=git_revision())
ds = ensure_data(cfg, False)
cell = run_cell(cfg, ds, "gru", "rgb", False)
print("gru-rgb", cell["mean_iou"] if "mean_iou" in cell else list(cell)[:8])
