"""Tables (CSV and LaTeX), plots and report.md from a ``results.json`` written by ``darnn-bench run``.

``build(results_dir)`` needs nothing but that folder (and, for the qualitative strip, the dataset named
in results.json): ``darnn-bench tables RESULTS`` rebuilds everything without training.
"""
from __future__ import annotations

import math
import os
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pandas as pd

from scenegen import format as fmt
from scenegen.errors import UserError

from . import paper_numbers as paper
from .points import (ablation_comparisons, class_precision_recall, map_iou_2d, object_classes, points_intervals,
                     scored_mapping, source_text)
from .presets import class_weights_text
from .results import write_csv

INPUT_NAMES = {"rgb": "RGB", "depth": "Depth", "normal": "Normal", "rgbd": "RGB-D"}
MODEL_NAMES = {"fcn": "FCN", "darnn": "DA-RNN", "fcn8s": "FCN-8s", "gru": "GRU-RNN"}


class Table:
    """A results table as a pandas DataFrame (cells: numbers or text, one row label column first), which
    cells are bold, and a note. Written with pandas: CSV (``to_csv``), LaTeX (``Styler.to_latex``, booktabs
    rules, bold cells) and markdown (``to_markdown``, for the report)."""

    def __init__(self, name: str, header: list[str], rows: list[list], bold: set | None = None, note: str = ""):
        self.name, self.note = name, note
        self.df = pd.DataFrame(rows, columns=header, dtype=object)
        mask = np.zeros(self.df.shape, dtype=bool)
        for i, j in bold or ():
            mask[i, j] = True
        self.bold = pd.DataFrame(mask, index=self.df.index, columns=self.df.columns)

    @property
    def header(self) -> list[str]:
        return list(self.df.columns)

    @property
    def rows(self) -> list[list]:
        return self.df.values.tolist()

    @staticmethod
    def fmt(v, digits: int = 1) -> str:
        if v is None or (isinstance(v, float) and math.isnan(v)):
            return "-"
        if isinstance(v, float):
            return f"{v:.{digits}f}"
        return str(v)

    @staticmethod
    def _csv_value(v):
        if v is None or (isinstance(v, float) and math.isnan(v)):
            return ""
        return f"{v:.4f}" if isinstance(v, float) else v

    def csv(self) -> str:
        return self.df.map(self._csv_value).to_csv(index=False, lineterminator="\n")

    def latex(self) -> str:
        sty = self.df.style.format(self.fmt, escape="latex").format_index(escape="latex", axis=1).hide(axis="index")
        sty = sty.apply(lambda _: np.where(self.bold.to_numpy(), "textbf:--rwrap;", ""), axis=None)
        return sty.to_latex(hrules=True, column_format="l" + "c" * (len(self.df.columns) - 1))

    def markdown(self) -> str:
        shown = self.df.map(self.fmt).mask(self.bold, self.df.map(lambda v: f"**{self.fmt(v)}**"))
        return shown.to_markdown(index=False, disable_numparse=True) + "\n"


def interval_text(c: dict | None) -> str:
    """A paired-bootstrap comparison as "+2.1 [+0.8, +3.5]" (mean IoU points); "" when there is none."""
    if not c:
        return ""
    return f"{100 * c['difference']:+.1f} [{100 * c['low']:+.1f}, {100 * c['high']:+.1f}]"


def verdict(c: dict) -> str:
    """Whether a comparison's 95% interval excludes zero."""
    if c["low"] > 0:
        return "a gain (the interval excludes 0)"
    if c["high"] < 0:
        return "a loss (the interval excludes 0)"
    return "not distinguishable from 0 (the interval contains it)"


def _bold_max(rows: list[list], first_col: int = 1) -> set:
    bold = set()
    for i, r in enumerate(rows):
        vals = [(v, j) for j, v in enumerate(r) if j >= first_col and isinstance(v, float) and not math.isnan(v)]
        if vals:
            top = max(v for v, _ in vals)
            bold |= {(i, j) for v, j in vals if v == top}
    return bold


def _pct(v):
    return None if v is None else 100.0 * v


def iou_table(results: dict, cells: list[str], name: str, improvement: bool) -> Table | None:
    cells = [c for c in cells if c in results["cells"]]
    if not cells:
        return None
    classes = results["classes"]
    header = ["Methods"] + [f"{MODEL_NAMES[results['cells'][c]['model']]} {INPUT_NAMES[results['cells'][c]['input']]}"
                            for c in cells]
    rows = []
    for cls in classes:
        rows.append([cls.capitalize()] + [_pct(results["cells"][c]["eval"]["per_class_iou"].get(cls)) for c in cells])
    rows.append(["MEAN"] + [_pct(results["cells"][c]["eval"]["mean_iou"]) for c in cells])
    bold = _bold_max(rows)
    several = [len(results["cells"][c].get("seeds", [0])) > 1 for c in cells]  # a cell of one seed has no sd
    if any(several):
        rows.append(["MEAN, sd over seeds"] + [_pct(results["cells"][c]["eval"].get("mean_iou_seed_sd")) if many
                                               else None for c, many in zip(cells, several)])
    comparisons = results.get("comparisons", {})
    if improvement:
        row = ["Improvement of DA-RNN over FCN"]
        for c in cells:
            m, i = results["cells"][c]["model"], results["cells"][c]["input"]
            comp = comparisons.get(f"darnn-vs-fcn-{i}")
            if m == "darnn" and comp:
                row.append(interval_text(comp))
            elif m == "darnn" and f"fcn-{i}" in results["cells"]:  # results.json from before the intervals
                row.append(f"{100 * (results['cells'][c]['eval']['mean_iou'] - results['cells'][f'fcn-{i}']['eval']['mean_iou']):+.1f}")
            else:
                row.append("")
        rows.append(row)
    else:  # architectures: each over the one before it in the paper's order
        steps = {"fcn-rgb": "fcn-vs-fcn8s-rgb", "gru-rgb": "gru-vs-fcn-rgb", "darnn-rgb": "darnn-vs-gru-rgb"}
        if any(steps.get(c) in comparisons for c in cells):
            rows.append(["over the column before (95% CI)"] + [interval_text(comparisons.get(steps.get(c, ""))) for c in cells])
    return Table(name, header, rows, bold, note="Differences: mean IoU points, 95% paired-bootstrap interval over "
                 "test videos in brackets." if comparisons else "")


def points_table(results: dict) -> Table | None:
    mapping = scored_mapping(results)
    if not mapping:
        return None
    real = results.get("protocol") == "rgbd-scenes"
    header = ["Class"] + [f"DA-RNN RGB-D, {source_text(p)} (P / R)" for p in mapping] + (["the paper (Table 4)"] if real else [])
    classes = object_classes(results)
    pooled = {p: class_precision_recall(scenes, classes) for p, scenes in mapping.items()}
    rows = []
    for cls in classes:
        row = [cls.capitalize()]
        for p in mapping:
            pr = pooled[p].get(cls)
            row.append(f"{Table.fmt(_pct(pr[0]))} / {100 * pr[1]:.1f}" if pr else "-")
        if real:
            row.append(" / ".join(f"{v:.1f}" for v in paper.TABLE4[cls]) if cls in paper.TABLE4 else "-")
        rows.append(row)
    ci = points_intervals(results)
    them = [f"{paper.TABLE4_MEAN['precision']:.1f} / {paper.TABLE4_MEAN['recall']:.1f}"] if real else []
    rows.append(["MEAN"] + [" / ".join(Table.fmt(100 * ci[p][k]["value"]) for k in ("precision", "recall"))
                            for p in mapping] + them)
    rows.append(["MEAN, 95% CI over videos"] + [" / ".join(_range_text(ci[p][k]) for k in ("precision", "recall"))
                                                for p in mapping] + ([""] if real else []))
    ab = ablation_comparisons(results)
    if ab:  # the ablations on the dataset's poses, each minus the plain map, paired over the videos
        diff = {s: " / ".join(f"{100 * c[k]['value']:+.1f} [{100 * c[k]['low']:+.1f}, {100 * c[k]['high']:+.1f}]"
                              for k in ("precision", "recall")) for s, c in ab.items()}
        rows.append(["minus gt poses (95% CI)"] + [diff.get(p, "") for p in mapping] + ([""] if real else []))
    rows.append(["2D mean IoU of the map (%)"] + [Table.fmt(_pct(map_iou_2d(mapping[p]))) for p in mapping]
                + ([""] if real else []))
    return Table("points", header, rows)


def _points_difference(x: dict) -> str:
    """A Table 4 difference {"value", "low", "high"} (fractions) as "+1.2 [-0.3, +2.6] points, a gain ..."."""
    words = verdict(x)
    return f"{100 * x['value']:+.1f} [{100 * x['low']:+.1f}, {100 * x['high']:+.1f}] points, {words}"


def _range_text(x: dict) -> str:
    """A bootstrap interval {"low", "high"} (fractions) as "[83.7, 88.2]"."""
    return f"[{Table.fmt(100 * x['low'])}, {Table.fmt(100 * x['high'])}]"


class StartAblation(NamedTuple):
    """How the tables name a cell's start ablation (its key: experiments.ABLATION_KEYS' values)."""
    column: str  # the ablation table's column of its mean IoU
    over: str  # its name in "... over FCN"
    label: str  # beside the cell's name in the curves
    vs_fcn: str  # its comparison with the FCN (experiments.COMPARISONS), {} the input


START_ABLATIONS = {
    "paper_start": StartAblation("started from VGG16 (the paper)", "VGG16 start", "from VGG16",
                                 "paper-start-darnn-vs-fcn-{}"),
    "fcn_start": StartAblation("fine-tuned from the FCN", "FCN start", "from the FCN", "fcn-start-darnn-vs-fcn-{}"),
}


def start_runs(results: dict) -> list[tuple[str, dict]]:
    """(label, training summary) of every start ablation in a run, e.g. ("darnn-depth (from the FCN)", ...)."""
    return [(f"{k} ({ab.label})", c[f"{key}_train"]) for k, c in results["cells"].items()
            for key, ab in START_ABLATIONS.items() if f"{key}_train" in c]


def ablation_table(results: dict) -> Table | None:
    rows = []
    comp = results.get("comparisons", {})
    for key, c in results["cells"].items():
        if c["model"] != "darnn":
            continue
        i = c["input"]
        fcn = results["cells"].get(f"fcn-{i}")
        q = c["eval"].get("association", {})
        rows.append([f"DA-RNN {INPUT_NAMES[i]}", _pct(c["eval"]["mean_iou"]),
                     _pct(c.get("no_association", {}).get("mean_iou")), _pct(c.get("icp_poses", {}).get("mean_iou")),
                     _pct(fcn["eval"]["mean_iou"]) if fcn else None,
                     interval_text(comp.get(f"association-darnn-{i}")), interval_text(comp.get(f"icp-poses-darnn-{i}")),
                     interval_text(comp.get(f"darnn-vs-fcn-{i}")),
                     _pct(q.get("associated_fraction")), _pct(q.get("instance_agreement"))])
    if not rows:
        return None
    header = ["Network", "mean IoU (dataset poses)", "without association", "KinectFusion poses", "FCN, same input",
              "association's gain (95% CI)", "KinectFusion poses - dataset poses (95% CI)", "over FCN (95% CI)",
              "pixels associated (%)", "pairs on the same instance (%)"]
    starts = [c for c in results["cells"].values() if c["model"] == "darnn"]
    for key, ab in START_ABLATIONS.items():  # DA-RNN from the other start beside the preset's
        if any(key in c for c in starts):
            header += [ab.column, "FCN start - VGG16 start (95% CI)", f"{ab.over} over FCN (95% CI)"]
            for r, c in zip(rows, starts):
                r += [_pct(c.get(key, {}).get("mean_iou")), interval_text(comp.get(f"fcn-start-darnn-{c['input']}")),
                      interval_text(comp.get(ab.vs_fcn.format(c["input"])))]
    return Table("ablations", header, rows, _bold_max([r[:5] for r in rows]),
                 note="Differences: mean IoU points, 95% paired-bootstrap interval over test videos in brackets.")


def _median(values: list) -> float | None:
    """The median of the values that are there (None and 0 dropped: a stage that did not run)."""
    v = [x for x in values if x]
    return float(np.median(v)) if v else None


def runtime_table(results: dict) -> Table:
    rows = []
    for key, c in results["cells"].items():
        rows.append([f"{MODEL_NAMES[c['model']]} {INPUT_NAMES[c['input']]}", c["train"]["frames_per_second"],
                     c["eval"]["frames_per_second"]])
    header = ["Method", "training frames/s", "inference frames/s"]
    # one row per pose source (medians over the fused videos: 8 rows of near-equal numbers say less); the
    # whole system's frames/s is an inference figure, so it goes in that column
    for poses, scenes in (results.get("mapping") or {}).items():
        sf = [st["stage_fps"] for st in scenes.values()]
        fusion = [1.0 / sum(1.0 / f[k] for k in ("integrate", "raycast") if f.get(k)) for f in sf]
        rows.append([f"system, {source_text(poses)} ({len(sf)} video{'s' * (len(sf) != 1)}, medians): network "
                     f"{Table.fmt(_median([f.get('network') for f in sf]))}, tracking "
                     f"{Table.fmt(_median([f.get('track') for f in sf]))}, fusion {Table.fmt(_median(fusion))} frames/s",
                     None, _median([st["fps"] for st in scenes.values()])])
    return Table("runtime", header, rows,
                 note=f"peak memory {results.get('peak_rss_bytes', 0) / 2 ** 30:.2f} GiB (the run's largest process); "
                      f"device {results.get('device')}, {results.get('torch_threads')} threads")


def noise_table(results: dict) -> Table | None:
    """The sim-to-real table (``--experiment noise``): FCN and DA-RNN Depth by training and test data."""
    nz = results.get("noise")
    if not nz:
        return None
    keys = ["clean->clean", "clean->noisy", "noisy->noisy", "noisy->clean"]
    header = ["Depth input"] + [f"trained {k.split('->')[0]}, tested {k.split('->')[1]}" for k in keys]
    rows = [[MODEL_NAMES[m]] + [_pct(nz["mean_iou"][k][m]) for k in keys] for m in ("fcn", "darnn")]
    rows.append(["DA-RNN - FCN (95% CI)"] + [interval_text(_difference(nz["comparisons"][k])) for k in keys])
    return Table("noise", header, rows, note=f"Mean IoU (%); noise: {nz['model']} (scenegen.noise); differences "
                 f"in mean IoU points with a 95% paired-bootstrap interval over the {len(nz['test_scenes'])} test videos.")


def _difference(c: dict) -> dict:
    """A contrast_bootstrap result in paired_bootstrap's form (for interval_text and verdict)."""
    return {**c, "difference": c["value"]}


TABLE_NAMES = ("iou", "architectures", "seeds", "points", "ablations", "runtime", "noise")


def seeds_table(results: dict, cells: list[str]) -> Table | None:
    """Each seed's mean IoU of every cell trained with several, their mean and sd; for DA-RNN also its margin
    over the FCN of the same seed, and the interval over videos and seeds (benchmark.experiments.comparisons)."""
    cells = [c for c in cells if c in results["cells"] and len(results["cells"][c].get("seeds", [0])) > 1]
    if not cells:
        return None
    seeds = sorted({s for c in cells for s in results["cells"][c]["seeds"]})
    rows = []

    def row(name: str, per: dict, interval: str = "") -> list:
        v = np.array(list(per.values()), dtype=np.float64)
        return [name] + [_pct(per.get(s)) for s in seeds] + [_pct(v.mean()), _pct(v.std(ddof=1)), interval]

    for c in cells:
        cell = results["cells"][c]
        per = dict(zip(cell["seeds"], cell["eval"]["mean_iou_seeds"]))
        rows.append(row(f"{MODEL_NAMES[cell['model']]} {INPUT_NAMES[cell['input']]}", per))
        fcn = results["cells"].get(f"fcn-{cell['input']}")
        if cell["model"] == "darnn" and fcn and fcn.get("seeds") == cell["seeds"]:  # paired by seed
            diff = {s: a - b for s, a, b in zip(cell["seeds"], cell["eval"]["mean_iou_seeds"], fcn["eval"]["mean_iou_seeds"])}
            rows.append(row(f"DA-RNN - FCN {INPUT_NAMES[cell['input']]}", diff,
                            interval_text(results.get("comparisons", {}).get(f"darnn-vs-fcn-{cell['input']}"))))
    return Table("seeds", ["cell"] + [f"seed {s}" for s in seeds] + ["mean", "sd", "95% CI over videos and seeds"],
                 rows, note="Mean IoU (%) of each seed; the interval resamples the test videos and the seeds.")


def build_tables(results: dict) -> list[Table]:
    cells = list(results["cells"])
    inputs = [c for m in ("fcn", "darnn") for c in cells if results["cells"][c]["model"] == m]
    order = {i: n for n, i in enumerate(INPUT_NAMES)}
    inputs.sort(key=lambda c: (results["cells"][c]["model"] != "fcn", order[results["cells"][c]["input"]]))
    # Table 1 only when the architectures experiment ran (FCN and DA-RNN RGB alone are Table 3's columns)
    arch = [f"{m}-rgb" for m in ("fcn8s", "fcn", "gru", "darnn")] if {"fcn8s-rgb", "gru-rgb"} & set(cells) else []
    tables = [iou_table(results, inputs, "iou", True), iou_table(results, arch, "architectures", False),
              seeds_table(results, inputs + [c for c in arch if c not in inputs]), points_table(results),
              ablation_table(results), runtime_table(results), noise_table(results)]
    return [t for t in tables if t is not None]


def _write(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)


def _colours(results: dict, classes: list[dict]) -> np.ndarray:
    """(256, 3) uint8: each class's colour at its id (the dataset's), grey for the rest (IGNORE: unlabelled)."""
    out = np.full((256, 3), 128, dtype=np.uint8)
    for c in classes:
        out[c["id"]] = c["color"]
    return out


def plot_losses(results: dict, path: Path) -> None:
    import matplotlib.pyplot as plt

    fig, (ax, vax) = plt.subplots(1, 2, figsize=(11, 4))
    runs = [(key, c["train"]) for key, c in results["cells"].items()]
    runs += start_runs(results)
    for key, tr in runs:
        loss = np.asarray(tr["losses"], dtype=np.float64)
        k = max(1, len(loss) // 50)
        smooth = np.convolve(loss, np.ones(k) / k, mode="valid")
        line, = ax.plot(np.arange(len(smooth)) + k, smooth, label=key)
        val = tr.get("validation") or []
        if val:
            vax.plot([v["iteration"] for v in val], [100 * v["mean_iou"] for v in val], "o-", color=line.get_color(),
                     label=key)
    ax.set_xlabel("iteration")
    ax.set_ylabel("training loss (running mean)")
    ax.set_yscale("log")
    ax.legend(fontsize=7)
    vax.set_xlabel("iteration")
    vax.set_ylabel("mean IoU (%), validation videos")
    vax.set_title("validation", fontsize=9)
    if vax.lines:
        vax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_iou_bars(results: dict, path: Path) -> None:
    import matplotlib.pyplot as plt

    cells = list(results["cells"])
    classes = results["classes"]
    fig, ax = plt.subplots(figsize=(max(7, 1.2 * len(classes)), 4))
    width = 0.8 / max(1, len(cells))
    for j, key in enumerate(cells):
        iou = [results["cells"][key]["eval"]["per_class_iou"].get(c) for c in classes]
        ax.bar(np.arange(len(classes)) + j * width, [100 * v if v is not None else 0 for v in iou], width, label=key)
    ax.set_xticks(np.arange(len(classes)) + 0.4 - width / 2, classes, rotation=30)
    ax.set_ylabel("IoU (%)")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def recorded_data(results: dict, data=None):
    """The DataSpec a run read (results.json's ``data``: a spec, or a folder before specs were recorded);
    ``data`` (a DataSpec) replaces its folder and reading options, keeping the run's size and frame step."""
    from dataclasses import replace

    from scenegen.layouts import DataSpec

    rec = results["data"]
    spec = DataSpec.from_dict(rec) if isinstance(rec, dict) else DataSpec(str(rec))
    if data is not None:
        spec = replace(spec, path=data.path, format=data.format, intrinsics=data.intrinsics, depth_scale=data.depth_scale)
    return spec


def plot_qualitative(results: dict, path: Path, root: Path, frames: int = 3, data=None) -> bool:
    """RGB, depth, ground truth, FCN and DA-RNN labels for a few test frames (one input with both). Without the
    dataset or the frames' predictions (a folder of committed outputs only) an earlier figure stays. Whether
    there is one."""
    import matplotlib.pyplot as plt

    from scenegen.layouts import open_dataset

    pairs = [c["input"] for c in results["cells"].values() if c["model"] == "fcn"
             and f"darnn-{c['input']}" in results["cells"]]
    try:
        ds = open_dataset(recorded_data(results, data))
    except UserError:
        return path.is_file()
    if not pairs:
        return False
    inp = pairs[0]
    scene_name = results["cells"][f"fcn-{inp}"]["test_scenes"][0]
    scene = ds.scene(scene_name)
    idx = np.linspace(0, len(scene) - 1, frames).astype(int)
    pred = lambda m, i: root / "predictions" / f"{m}-{inp}" / f"seed{results['seed']}" / scene_name / f"{i:06d}.png"  # noqa: E731
    if not all(pred(m, int(i)).is_file() for m in ("fcn", "darnn") for i in idx):
        return path.is_file()
    colours = _colours(results, ds.classes)
    cols = ["RGB", "depth", "ground truth", f"FCN {INPUT_NAMES[inp]}", f"DA-RNN {INPUT_NAMES[inp]}"]
    fig, axes = plt.subplots(frames, 5, figsize=(12, 2.2 * frames), squeeze=False)
    for r, i in enumerate(idx):
        f = scene.frame(int(i))
        preds = [fmt.read_png(pred(m, int(i))) for m in ("fcn", "darnn")]
        for c, img in enumerate([f.color, f.depth, colours[f.label], colours[preds[0]], colours[preds[1]]]):
            axes[r, c].imshow(img, cmap="viridis" if c == 1 else None)
            axes[r, c].set_axis_off()
            if r == 0:
                axes[r, c].set_title(cols[c], fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def plot_map(results: dict, root: Path) -> bool:
    """map.png: the first ground-truth-pose map of Table 4 (``mapping/gt/<scene>/map.ply``) rendered
    offscreen (benchmark.map_figure); without the map (a folder of committed outputs only) an earlier
    map.png stays. Whether there is one."""
    scenes = sorted(results.get("mapping", {}).get("gt", {}))
    folder = root / "mapping" / "gt" / scenes[0] if scenes else None
    if folder is not None and (folder / "map.ply").is_file() and (folder / "trajectory.txt").is_file():
        from .map_figure import render_map

        try:
            render_map(folder / "map.ply", folder / "trajectory.txt", root / "map.png")
        except (ValueError, RuntimeError, ImportError, OSError) as e:  # no GL here, or an empty map
            print(f"map.png not drawn: {e}")
    return (root / "map.png").is_file()


def _paper_iou_table(results: dict) -> Table | None:
    keys = [(c["model"], c["input"]) for c in results["cells"].values() if c["model"] in ("fcn", "darnn")]
    keys = sorted(set(keys), key=lambda k: (k[0] != "fcn", list(INPUT_NAMES).index(k[1])))
    if not keys:
        return None
    name, table = paper.inputs_table(results.get("protocol", "shapenet-scene"))
    header = ["mean IoU (%)"] + [f"{MODEL_NAMES[m]} {INPUT_NAMES[i]}" for m, i in keys]
    ours = ["ours"] + [_pct(results["cells"][f"{m}-{i}"]["eval"]["mean_iou"]) for m, i in keys]
    theirs = [f"paper ({name})"] + [table[k]["mean"] for k in keys]
    return Table("iou-vs-paper", header, [ours, theirs])


def _paper_class_table(results: dict, keys: list[str], numbers: dict, name: str) -> Table | None:
    """The paper's per-class IoU for ``keys`` (cells) beside ours, for the classes both have."""
    keys = [k for k in keys if k in results["cells"]]
    shared = [c for c in results["classes"] if c in next(iter(numbers.values()))]
    if not keys or not shared:
        return None
    header = ["Class"] + [f"{MODEL_NAMES[results['cells'][k]['model']]} {INPUT_NAMES[results['cells'][k]['input']]} "
                          f"(ours / paper)" for k in keys]
    rows = []
    for cls in shared + ["mean"]:
        row = [cls.capitalize() if cls != "mean" else "MEAN"]
        for k in keys:
            c = results["cells"][k]
            ours = c["eval"]["mean_iou"] if cls == "mean" else c["eval"]["per_class_iou"].get(cls)
            theirs = numbers.get(c["model"] if name == "Table 1" else (c["model"], c["input"]), {}).get(cls)
            row.append(f"{Table.fmt(_pct(ours))} / {Table.fmt(theirs)}")
        rows.append(row)
    return Table(f"{name.lower().replace(' ', '')}-vs-paper", header, rows)


def _paragraphs(results: dict) -> dict[str, str]:
    cells = results["cells"]
    comp = results.get("comparisons", {})
    text = {}
    lines, found = [], []
    _, table = paper.inputs_table(results.get("protocol", "shapenet-scene"))
    for i in INPUT_NAMES:
        c = comp.get(f"darnn-vs-fcn-{i}")
        if c:
            found.append(c)
            pd = table[("darnn", i)]["mean"] - table[("fcn", i)]["mean"]
            lines.append(f"{INPUT_NAMES[i]}: DA-RNN minus FCN is {interval_text(c)} points here, {verdict(c)}; "
                         f"the paper has {pd:+.1f}")
    if lines:
        p, c = results["preset"], found[0]
        start = (results.get("backbone") or {}).get("spec") or "scratch"
        text["iou"] = ("; ".join(lines) + f". Intervals: 95% paired bootstrap over the {c['videos']} test videos "
                       f"({c['samples']} resamples, mean over {c['seeds']} seed(s)). Absolute values are not the "
                       f"paper's setting: preset {p['name']} ({p['width']}x{p['height']}, VGG width {p['vgg_width']}, "
                       f"backbone from {start}, {p['iterations'].get('fcn')} FCN / {p['iterations'].get('darnn')} "
                       f"DA-RNN iterations; the paper: 640x480, ImageNet VGG16, 40k iterations).")
        if p.get("recurrent_start") == "fcn":
            text["iou"] += (f" DA-RNN (and GRU-RNN) start from the trained FCN of the same input and seed and are "
                            f"fine-tuned for {p['iterations'].get('darnn')} iterations at lr "
                            f"{p.get('lrs', {}).get('darnn', p['lr'])} (preset recurrent_start = fcn), a variant: the "
                            f"paper starts them from VGG16; that start is in the ablation table.")
        else:
            clip = (p.get("clip_lengths") or {}).get("darnn", 3)  # as recorded; 3: TrainConfig's default
            text["iou"] += (f" DA-RNN (and GRU-RNN) start from VGG16 as in the paper, trained on {clip}-frame clips "
                            f"at lr {p.get('lrs', {}).get('darnn', p['lr'])}"
                            + (f"; DA-RNN fine-tuned from the trained FCN ({p['fcn_start_iterations']} iterations at "
                               f"lr {p['fcn_start_lr']}) is in the ablation table" if p.get("fcn_start_inputs") else "")
                            + ".")
        if class_weights_text(p):
            text["iou"] += (f" The networks are trained with a class-balanced cross-entropy, class weights (median "
                            f"frequency / frequency) {class_weights_text(p)} over the train split (preset "
                            f"class_weight_power{', class_weight_powers per input' if p.get('class_weight_powers') else ''}"
                            f"), a variant: the paper's loss is unweighted.")
    arch = [k for k in ("fcn8s-rgb", "fcn-rgb", "gru-rgb", "darnn-rgb") if k in cells]
    if {"fcn8s-rgb", "gru-rgb"} & set(arch):
        order = sorted(arch, key=lambda k: cells[k]["eval"]["mean_iou"])
        steps = [(n, comp[n]) for n in ("fcn-vs-fcn8s-rgb", "gru-vs-fcn-rgb", "darnn-vs-gru-rgb") if n in comp]
        text["architectures"] = ("Ordered by mean IoU here: " + " < ".join(MODEL_NAMES[k.split("-")[0]] for k in order)
                                 + "; the paper (Table 1, on real RGB-D Scene data) has FCN-8s < FCN < GRU-RNN < DA-RNN "
                                 f"({', '.join(f'{v}' for v in paper.TABLE1_MEAN.values())})."
                                 + "".join(f" {n.replace('-vs-', ' minus ').replace('-rgb', '')}: {interval_text(c)}, "
                                           f"{verdict(c)}." for n, c in steps))
        p = results.get("preset") or {}
        if "gru-rgb" in arch and p.get("gru_start") == "identity":
            scale, bias = p.get("gru_scale", 1.0), p.get("gru_update_bias", 0.0)
            text["architectures"] += (f" GRU-RNN's ConvGRU starts as the identity on the FCN's embedding (read / "
                                      f"{scale:g}, update gate sigmoid({bias:g}); preset gru_start = identity), "
                                      "not at PyTorch's init.")
    ab = [(c["input"], c) for c in cells.values() if c["model"] == "darnn" and "no_association" in c]
    if ab:
        ate = results.get("kinfu_ate_rmse") or {}
        ate_text = (f" (their ATE RMSE on these test videos: median {1000 * float(np.median(list(ate.values()))):.2f} mm)"
                    if ate else "")
        parts = []
        for i, c in ab:
            assoc, icp = comp.get(f"association-darnn-{i}"), comp.get(f"icp-poses-darnn-{i}")
            d = 100 * (c["eval"]["mean_iou"] - c["no_association"]["mean_iou"])
            part = (f"{INPUT_NAMES[i]}: carrying the states adds {interval_text(assoc)} points, {verdict(assoc)}"
                    if assoc else f"{INPUT_NAMES[i]}: carrying the states adds {d:+.1f} points")
            if "icp_poses" in c:
                part += (f". KinectFusion's poses{ate_text} instead of the dataset's change the mean IoU by "
                         + (interval_text(icp) if icp else f"{100 * (c['icp_poses']['mean_iou'] - c['eval']['mean_iou']):+.1f}"))
            fs, ps = comp.get(f"fcn-start-darnn-{i}"), comp.get(f"paper-start-darnn-vs-fcn-{i}")
            if fs and ps:
                tr = c.get("paper_start_train", {})
                part += (f". Started from VGG16 as in the paper ({len(tr.get('losses', []))} iterations), DA-RNN "
                         f"{INPUT_NAMES[i]} reaches {100 * c['paper_start']['mean_iou']:.1f}: {interval_text(ps)} over "
                         f"FCN, {verdict(ps)}; the start from the trained FCN adds {interval_text(fs)}, {verdict(fs)}")
            ff = comp.get(f"fcn-start-darnn-vs-fcn-{i}")
            if fs and ff:
                tr = c.get("fcn_start_train", {})
                part += (f". Fine-tuned from the trained FCN instead ({len(tr.get('losses', []))} iterations), DA-RNN "
                         f"{INPUT_NAMES[i]} reaches {100 * c['fcn_start']['mean_iou']:.1f}: {interval_text(ff)} over "
                         f"FCN, {verdict(ff)}; {interval_text(fs)} over the start from VGG16, {verdict(fs)}")
            parts.append(part)
        text["ablations"] = ". ".join(parts) + (". The paper has no such table; it attributes DA-RNN's gain over FCN "
                                                "to the recurrence through the association.")
    nz = results.get("noise")
    if nz:
        c = nz["comparisons"]
        m = _difference(c["margin-noisy-minus-clean"])
        text["noise"] = (f"DA-RNN's margin over FCN trained and tested on noisy depth minus the margin on clean depth: "
                         f"{interval_text(m)} points, {verdict(m)} (does the recurrence help more when single frames "
                         f"are worse?). The noise costs FCN trained on clean renders "
                         f"{interval_text(_difference(c['fcn-noisy-test-clean-train']))} and DA-RNN "
                         f"{interval_text(_difference(c['darnn-noisy-test-clean-train']))}; training on the noisy twin "
                         f"gives back {interval_text(_difference(c['fcn-noisy-train-on-noisy-test']))} (FCN) and "
                         f"{interval_text(_difference(c['darnn-noisy-train-on-noisy-test']))} (DA-RNN) on the noisy "
                         f"test videos.")
        ates = nz.get("kinfu") or {}
        if ates:
            med = {k: float(np.median([r[k] for r in ates.values() if k in r])) for k in next(iter(ates.values()))}
            text["noise"] += (" KinectFusion's ATE RMSE (median over " + str(len(ates)) + " test videos): " + ", ".join(
                f"{k.replace('_', ' on ')} depth {1000 * v:.2f} mm" for k, v in med.items()) + ".")
    if results.get("mapping"):
        fps = [st["fps"] for scenes in results["mapping"].values() for st in scenes.values()]
        text["runtime"] = (f"The whole system (network, tracking, fusion) ran at {min(fps):.2f}-{max(fps):.2f} frames/s "
                           f"here on {results.get('device')}; the paper reports {paper.SYSTEM_FPS:.0f} frames/s on a GPU "
                           f"at 640x480.")
    if scored_mapping(results):
        n = sum(len(v) for v in results["mapping"].values()) // max(len(results["mapping"]), 1)
        folds = results.get("mapping_folds", 1)
        how = ("Each labelled point of the dataset's cloud is projected into every frame with the dataset's poses, "
               "visible where the frame's depth agrees with its own, and labelled by the most frequent of the map's "
               "labels rendered into those frames (the paper's procedure)" if results.get("points_method") == "vote"
               else "3D points sampled on the scenes' meshes, kept when a frame sees them, labelled from the map")
        where = (f" on all {n} videos by two-fold cross-validation (each video mapped with the DA-RNN trained on the "
                 f"other fold), as the paper did" if folds == 2 else f" on {n} test videos")
        text["points"] = (f"{how}{where}; the paper's Table 4 (real data) has a mean of {paper.TABLE4_MEAN['precision']} / "
                          f"{paper.TABLE4_MEAN['recall']} for DA-RNN RGB-D. A class the network never predicts "
                          "on a video has recall 0 and no precision (-); the mean precision is over the classes "
                          "predicted. The means' intervals: 95% bootstrap over the fused videos (resample videos, "
                          "pool their point counts, average over classes).")
    return text


def claims(results: dict) -> list[str]:
    """Which of the paper's findings this run reproduces, each with its interval where it is a difference."""
    comp, out = results.get("comparisons", {}), []
    variant = (results.get("preset") or {}).get("recurrent_start") == "fcn"
    table, _ = paper.inputs_table(results.get("protocol", "shapenet-scene"))
    for i in INPUT_NAMES:
        c = comp.get(f"darnn-vs-fcn-{i}")
        if c:
            ok = "reproduced" if c["low"] > 0 else "not reproduced"
            how = "; DA-RNN fine-tuned from the FCN" if variant else ""
            out.append(f"DA-RNN beats FCN on {INPUT_NAMES[i]} ({table}{how}): {ok}, {interval_text(c)}.")
        c = comp.get(f"paper-start-darnn-vs-fcn-{i}")
        if c:
            ok = "reproduced" if c["low"] > 0 else "not reproduced"
            out.append(f"DA-RNN beats FCN on {INPUT_NAMES[i]} with the paper's start (VGG16): {ok}, {interval_text(c)}.")
    steps = [comp.get(n) for n in ("fcn-vs-fcn8s-rgb", "gru-vs-fcn-rgb", "darnn-vs-gru-rgb")]
    if all(steps):
        ok = "reproduced" if all(c["low"] > 0 for c in steps) else "not reproduced"
        out.append(f"Table 1's order FCN-8s < FCN < GRU-RNN < DA-RNN: {ok} (each step "
                   + ", ".join(interval_text(c) for c in steps) + ").")
    for i in INPUT_NAMES:
        c = comp.get(f"association-darnn-{i}")
        if c:
            ok = "reproduced" if c["low"] > 0 else "not reproduced"
            out.append(f"The recurrence through the association helps DA-RNN {INPUT_NAMES[i]}: {ok}, {interval_text(c)}.")
    ci = points_intervals(results)
    if ci:
        def pct(x: dict) -> str:
            return f"{Table.fmt(100 * x['value'])} {_range_text(x)}"
        out.append(f"3D point precision / recall (Table 4: {paper.TABLE4_MEAN['precision']} / "
                   f"{paper.TABLE4_MEAN['recall']}; 95% bootstrap interval over the fused videos): " + ", ".join(
                       f"{source_text(p)} {pct(c['precision'])} / {pct(c['recall'])}" for p, c in ci.items()) + ".")
        for source, c in ablation_comparisons(results).items():
            out.append(f"Table 4 with {source_text(source)[len('gt poses, '):]} minus the plain map (dataset poses; "
                       f"paired bootstrap over the videos): precision {_points_difference(c['precision'])}, recall "
                       f"{_points_difference(c['recall'])}.")
    return out or ["no comparison in this run"]


def validation_videos(results: dict) -> str:
    """Which videos the validation curves ran on, as the cells' training configs recorded them; a run from
    before the val split ran them on the first test videos."""
    for c in results.get("cells", {}).values():
        tc = c.get("train_config") or {}
        if tc.get("validation_scenes"):
            names = tc["validation_scenes"]
            return f"the {len(names)} {tc.get('validation_split', 'val')} video(s) ({', '.join(names)})"
    return f"the first {results.get('preset', {}).get('val_scenes')} test videos (a run from before the val split)"


def sections(results: dict, tables: list[Table] | None = None) -> dict[str, str]:
    """The run's published pieces as markdown, by name: each table (``iou``, ``architectures``, ``seeds``,
    ``points``, ``ablations``, ``runtime``, ``noise``) and what the report says under it (``iou-notes``, ...),
    the paper's numbers beside ours (``iou-paper``; on RGB-D Scenes ``iou-paper-classes`` and
    ``architectures-paper-classes``), the validation curves (``validation``), which of the paper's findings
    hold (``claims``) and ``provenance`` (what ran, where, how long). report.md and the marked sections of
    README and docs/ (benchmark.published) are made from these."""
    tables = build_tables(results) if tables is None else tables
    paras = _paragraphs(results)
    real = results.get("protocol") == "rgbd-scenes"
    inputs_name, inputs_numbers = paper.inputs_table(results.get("protocol", "shapenet-scene"))
    out = {t.name: t.markdown() for t in tables}
    pt = _paper_iou_table(results) if "iou" in out else None
    if pt:
        out["iou-paper"] = pt.markdown()
    if real and "iou" in out:
        pc = _paper_class_table(results, [c for c in results["cells"] if results["cells"][c]["model"] in ("fcn", "darnn")],
                                inputs_numbers, inputs_name)
        if pc:
            out["iou-paper-classes"] = pc.markdown()
    if real and "architectures" in out:
        pc = _paper_class_table(results, ["fcn8s-rgb", "fcn-rgb", "gru-rgb", "darnn-rgb"], paper.TABLE1, "Table 1")
        if pc:
            out["architectures-paper-classes"] = pc.markdown()
    for t in tables:
        notes = [x for x in (t.note, paras.get(t.name)) if x]
        if notes:
            out[f"{t.name}-notes"] = "\n\n".join(notes) + "\n"
    val = validation_table(results)
    if val:
        out["validation"] = (f"Mean IoU (%) on {validation_videos(results)} during training (the first seed); a "
                             "curve that falls while the loss keeps falling is overfitting.\n\n" + val.markdown())
    out["claims"] = "".join(f"- {line}\n" for line in claims(results))
    out["provenance"] = provenance_text(results)
    return out


def validation_table(results: dict) -> Table | None:
    """Each training's validation curve (mean IoU by iteration), the start ablations' too; None without."""
    curves = {k: c["train"].get("validation") for k, c in results["cells"].items() if c["train"].get("validation")}
    curves.update({k: tr["validation"] for k, tr in start_runs(results) if tr.get("validation")})
    if not curves:
        return None
    its = sorted({v["iteration"] for val in curves.values() for v in val})
    rows = [[k] + [next((_pct(v["mean_iou"]) for v in val if v["iteration"] == i), None) for i in its]
            for k, val in curves.items()]
    return Table("validation", ["cell"] + [str(i) for i in its], rows)


def provenance_text(results: dict) -> str:
    """One paragraph from results.json's ``provenance``: the revision, command, when, where, how long."""
    pv = results.get("provenance")
    if not pv:
        return "(this run recorded no provenance)\n"
    hours = pv["seconds"] / 3600
    dirty = " (with uncommitted changes)" if pv.get("dirty") else ""
    killed = pv.get("interrupted_calls", 0)
    counted = ("each " if killed > 1 else "") + "counted to its last record"
    calls = (f" in {pv['calls']} calls" + (f" ({killed} interrupted, {counted})" if killed else "")
             if pv.get("calls", 1) > 1 else "")
    return (f"`{pv['command']}` at {str(pv.get('revision'))[:7]}{dirty}, {pv['started']} to {pv['finished']}: "
            f"{hours:.2f} h{calls} on {pv['cores']} cores of {pv['cpu']}, peak memory "
            f"{pv['peak_rss_bytes'] / 2**30:.1f} GiB; torch {pv['torch']}, Python {pv['python']}.\n")


def build(root: Path | str, data=None) -> list[Path]:
    """Write every table (CSV, LaTeX), plot and report.md into ``root`` from its results.json (``data``: a
    DataSpec for the dataset where it has moved since the run, for the qualitative figure)."""
    root = Path(root)
    path = root / "results.json"
    if not path.is_file():
        raise UserError(f"{root} has no results.json (run darnn-bench run first)")
    try:
        results = fmt.read_json(path)
        tables = build_tables(results)
    except (ValueError, KeyError, TypeError) as e:
        raise UserError(f"{path} is malformed: {e}") from None
    written = [write_csv(results, root)]  # the tidy table (benchmark.results)
    for t in tables:
        for ext, text in (("csv", t.csv()), ("tex", t.latex())):
            _write(root / f"{t.name}.{ext}", text)
            written.append(root / f"{t.name}.{ext}")
    for name in set(TABLE_NAMES) - {t.name for t in tables}:  # a table an earlier build wrote that no longer applies
        for ext in ("csv", "tex"):
            (root / f"{name}.{ext}").unlink(missing_ok=True)
    plots = []
    if results["cells"]:
        plot_losses(results, root / "loss.png")
        plot_iou_bars(results, root / "iou_bars.png")
        plots += ["loss.png", "iou_bars.png"]
        if plot_qualitative(results, root / "qualitative.png", root, data=data):
            plots.append("qualitative.png")
    if plot_map(results, root):
        plots.append("map.png")
    written += [root / p for p in plots]
    p = results["preset"]
    data_text = (f"data {results['dataset']}, read at {p['width']}x{p['height']}"
                 + (f", every {p['frame_step']}th frame" if p.get("frame_step", 1) > 1 else "")
                 if results.get("dataset") else
                 f"{p['width']}x{p['height']}, {p['scenes']} scenes x {p['frames']} frames (50/50 train/test)")
    md = [f"# DA-RNN experiments, preset `{p['name']}`", "",
          f"{data_text}, VGG width {p['vgg_width']}, state size {p['dim']}, seed {results['seed']}, device "
          f"{results['device']}, git {results.get('git_revision')}. Every number is in `results.json`; predictions "
          f"in `predictions/`.", ""]
    made = {}
    for k, c in results["cells"].items():
        made.setdefault(str(c.get("git_revision") or "not recorded")[:12], []).append(k)
    if len(made) > 1 or results.get("git_revision") and str(results["git_revision"])[:12] not in made:
        md += ["Cells made at (git revision: cells): " + "; ".join(f"{r}: {', '.join(ks)}" for r, ks in made.items())
               + ".", ""]
    inputs_name = paper.inputs_table(results.get("protocol", "shapenet-scene"))[0]
    titles = {"iou": f"Pixel IoU by network input (the paper's {inputs_name})", "architectures":
              "Architectures on RGB (the paper's Table 1)", "points": "3D point precision / recall (the paper's Table 4)",
              "seeds": "Seeds", "ablations": "Ablations", "runtime": "Runtime",
              "noise": "Sensor noise: trained and tested on clean and on noisy depth (beyond the paper)"}
    blocks = sections(results, tables)
    for t in tables:
        md += [f"## {titles.get(t.name, t.name)}", "", blocks[t.name]]
        if "iou-paper" in blocks and t.name == "iou":
            md += ["Mean IoU beside the paper's:", "", blocks["iou-paper"]]
        if f"{t.name}-paper-classes" in blocks:
            which = inputs_name if t.name == "iou" else "Table 1"
            md += [f"Per class beside the paper's {which} (classes both have):", "", blocks[f"{t.name}-paper-classes"]]
        if f"{t.name}-notes" in blocks:
            md += [blocks[f"{t.name}-notes"]]
    if "validation" in blocks:
        md += ["## Validation curves", "", blocks["validation"]]
    md += ["## The paper's claims", "", blocks["claims"]]
    for pl in plots:
        md += [f"![{pl}]({pl})", ""]
    _write(root / "report.md", "\n".join(md))
    written.append(root / "report.md")
    return written
