"""TensorBoard event files for a training run (``RUN/tensorboard/``), when the optional ``tensorboard``
package is installed (``pip install -e '.[tensorboard]'``); without it training runs and says so once.

Logged: the loss and lr every iteration, the validation mean IoU at each validation, and the predicted
labels of a few test frames beside their ground truth (class colours) at each validation (at every
checkpoint when training runs no validation curve).
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import torch


LOG_DIR = "tensorboard"
_warned = False


def _colours(classes: list[dict]) -> np.ndarray:
    """(256, 3) uint8: the dataset's colour of each class id, grey for the rest (255: unlabelled)."""
    lut = np.full((256, 3), 128, dtype=np.uint8)
    for c in classes:
        lut[c["id"]] = c["color"]
    return lut


class TrainLog:
    """The run's TensorBoard writer, or nothing (``enabled`` False) where tensorboard is missing or on ranks > 0."""

    def __init__(self, run_dir: Path, enabled: bool = True, purge_step: int | None = None):
        self.writer = None
        if not enabled:
            return
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:  # torch's writer needs the tensorboard package
            global _warned
            if not _warned:
                logging.getLogger("darnn").warning("tensorboard is not installed: not writing TensorBoard logs "
                                                   "(pip install -e '.[tensorboard]')")
                _warned = True
            return
        # purge_step: a resumed run drops the events the interrupted one wrote after its last checkpoint
        self.writer = SummaryWriter(str(Path(run_dir) / LOG_DIR), purge_step=purge_step)

    @property
    def enabled(self) -> bool:
        return self.writer is not None

    def scalars(self, step: int, **values: float) -> None:
        if self.writer:
            for name, v in values.items():
                self.writer.add_scalar(name, v, step)

    def labels(self, step: int, predicted: list[np.ndarray], truth: list[np.ndarray], classes: list[dict]) -> None:
        """Predicted and true class ids (H, W) of a few frames, as one image per frame: truth above, prediction
        below, in the dataset's class colours ([{id, color}])."""
        if not self.writer:
            return
        lut = _colours(classes)
        for k, (p, t) in enumerate(zip(predicted, truth)):
            image = np.concatenate([lut[t], lut[p]], axis=0)  # (2H, W, 3) uint8
            self.writer.add_image(f"labels/frame{k}", torch.from_numpy(image), step, dataformats="HWC")

    def close(self) -> None:
        if self.writer:
            self.writer.flush()
            self.writer.close()
