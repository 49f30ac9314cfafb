"""The one place that picks the torch device; everything else follows its inputs' device."""
from __future__ import annotations

import torch

from scenegen.errors import UserError


def pick_device(preference: str = "auto") -> torch.device:
    """"auto": CUDA when present, else CPU; "cpu"; "cuda" or "cuda:N" (an error if there is none)."""
    if preference == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if preference == "cpu":
        return torch.device("cpu")
    if preference.startswith("cuda"):
        if not torch.cuda.is_available():
            raise UserError(f"--device {preference}: no CUDA device is available here")
        return torch.device(preference)
    raise UserError(f"unknown --device {preference!r}; expected auto, cpu or cuda[:N]")
