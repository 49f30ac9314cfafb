"""``darnn-bench compare A B``: run B against run A, per cell and class, with paired-bootstrap intervals.

Both runs must know the same classes, and a cell is compared only on the test videos both evaluated
(the same list, from the same dataset): the bootstrap resamples those videos once for both runs, so
the interval is of the difference itself (B minus A, IoU points), not of two separate estimates.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd

from scenegen import format as fmt
from scenegen.errors import UserError

from darnn.metrics import mean_precision_recall, paired_bootstrap, precision_recall_bootstrap

from .experiments import video_matrices
from .points import object_classes, point_counts, source_text
from .tables import INPUT_NAMES, MODEL_NAMES

COLUMNS = ["cell", "class", "A", "B", "B - A", "low", "high"]


def _results(root: Path) -> dict:
    path = Path(root) / "results.json"
    if not path.is_file():
        raise UserError(f"{root} has no results.json (a folder written by darnn-bench run)")
    try:
        return fmt.read_json(path)
    except ValueError as e:
        raise UserError(f"{path} is not valid JSON: {e}") from None


def _dataset_config(results: dict) -> dict | None:
    try:
        return fmt.read_json(Path(results["data"]) / fmt.DATASET_FILE)["config"]
    except (OSError, ValueError, KeyError, TypeError):
        return None  # the dataset is not on this machine: the video names alone are compared


def compare(a_root: Path, b_root: Path, samples: int = 2000) -> pd.DataFrame:
    """One row per (cell, class) and per cell's mean: A's and B's IoU (%), B - A and its 95% interval."""
    a, b = _results(a_root), _results(b_root)
    if a["classes"] != b["classes"]:
        raise UserError(f"{a_root} and {b_root} use other classes ({', '.join(a['classes'])} against "
                        f"{', '.join(b['classes'])}): their IoUs do not compare")
    da, db = _dataset_config(a), _dataset_config(b)
    if da is not None and db is not None and da != db:
        raise UserError(f"{a_root} and {b_root} were evaluated on other datasets ({a['data']} and {b['data']} "
                        f"differ in their settings): their test videos do not pair")
    common = [k for k in a["cells"] if k in b["cells"]]
    if not common:
        raise UserError(f"{a_root} and {b_root} have no cell in common (A: {', '.join(a['cells'])}; "
                        f"B: {', '.join(b['cells'])})")
    classes = a["classes"]
    rows = []
    for key in common:
        ca, cb = a["cells"][key], b["cells"][key]
        if ca["test_scenes"] != cb["test_scenes"]:
            raise UserError(f"cell {key}: {a_root} and {b_root} were evaluated on other test videos "
                            f"({len(ca['test_scenes'])} and {len(cb['test_scenes'])}, e.g. {ca['test_scenes'][0]} and "
                            f"{cb['test_scenes'][0]}); compare runs of one test split")
        scenes = ca["test_scenes"]
        ma, mb = video_matrices(ca["eval"], scenes), video_matrices(cb["eval"], scenes)
        name = f"{MODEL_NAMES[ca['model']]} {INPUT_NAMES[ca['input']]}"
        for idx, cls in [(None, "MEAN")] + list(enumerate(classes)):
            r = paired_bootstrap(mb, ma, samples, cls=idx)
            va = ca["eval"]["mean_iou"] if idx is None else ca["eval"]["per_class_iou"].get(cls)
            vb = cb["eval"]["mean_iou"] if idx is None else cb["eval"]["per_class_iou"].get(cls)
            rows.append([name, cls if idx is None else cls.capitalize(), _pct(va), _pct(vb),
                         100 * r["difference"], 100 * r["low"], 100 * r["high"]])
    rows += _points_rows(a, b, samples)
    return pd.DataFrame(rows, columns=COLUMNS)


def _points_rows(a: dict, b: dict, samples: int) -> list[list]:
    """Table 4's mean 3D precision and recall of B minus A, per pose source both fused, on the videos both
    fused (the same draws for both runs)."""
    classes = object_classes(a)
    rows = []
    for poses, scenes_a in (a.get("mapping") or {}).items():
        scenes_b = (b.get("mapping") or {}).get(poses, {})
        both = [s for s in scenes_a if s in scenes_b]
        if not both:
            continue
        ca = point_counts({s: scenes_a[s] for s in both}, classes)
        cb = point_counts({s: scenes_b[s] for s in both}, classes)
        d = precision_recall_bootstrap(cb, samples, minus=ca)
        va, vb = mean_precision_recall(ca.sum(0)), mean_precision_recall(cb.sum(0))  # (precision, recall)
        for j, k in enumerate(("precision", "recall")):
            rows.append([f"3D points, {source_text(poses)} ({len(both)} videos)", f"MEAN {k}", 100 * float(va[j]),
                         100 * float(vb[j]), 100 * d[k]["value"], 100 * d[k]["low"], 100 * d[k]["high"]])
    return rows


def _pct(v):
    return np.nan if v is None else 100.0 * v


def latex(df: pd.DataFrame) -> str:
    """A booktabs tabular; per row the better of A and B in bold."""
    sty = df.style.format(precision=1, na_rep="-").hide(axis="index")
    sty = sty.highlight_max(subset=["A", "B"], axis=1, props="textbf:--rwrap;")
    return sty.to_latex(hrules=True, column_format="ll" + "r" * (len(df.columns) - 2))


def markdown(df: pd.DataFrame) -> str:
    return df.to_markdown(index=False, floatfmt=".1f", missingval="-") + "\n"


def write(df: pd.DataFrame, out: Path, a_root: Path, b_root: Path) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    header = (f"B = {b_root} minus A = {a_root}: IoU (%) per cell and class, 95% paired bootstrap over the "
              f"test videos both runs evaluated; 3D points: Table 4's mean precision and recall (%) over the "
              f"videos both runs fused.\n\n")
    written = []
    for name, text in (("compare.csv", df.to_csv(index=False, float_format="%.4f")), ("compare.tex", latex(df)),
                       ("compare.md", header + markdown(df))):
        path = out / name
        tmp = path.with_name(f".{name}.tmp-{os.getpid()}")
        tmp.write_text(text)
        os.replace(tmp, path)
        written.append(path)
    return written
