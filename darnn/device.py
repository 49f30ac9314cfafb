"""The one place that picks the torch device; everything else follows its inputs' device."""
from __future__ import annotations

import contextlib
import os

import torch

from scenegen.errors import UserError


def pick_device(preference: str = "auto") -> torch.device:
    """"auto": CUDA when present, else CPU; "cpu"; "cuda" or "cuda:N" (an error if there is none).

    Under torchrun, "auto" and "cuda" give each process the device of its LOCAL_RANK (one GPU per rank).
    """
    if preference == "auto":
        preference = "cuda" if torch.cuda.is_available() else "cpu"
    if preference == "cpu":
        return torch.device("cpu")
    if preference.startswith("cuda"):
        if not torch.cuda.is_available():
            raise UserError(f"--device {preference}: no CUDA device is available here")
        if preference == "cuda" and "LOCAL_RANK" in os.environ:
            local = int(os.environ["LOCAL_RANK"])
            if local >= torch.cuda.device_count():
                raise UserError(f"LOCAL_RANK {local}: this node has {torch.cuda.device_count()} CUDA devices; "
                                f"start at most that many processes per node")
            return torch.device("cuda", local)
        return torch.device(preference)
    raise UserError(f"unknown --device {preference!r}; expected auto, cpu or cuda[:N]")


def match_numba_threads() -> None:
    """numba's kernels (the CPU paths of integration, association and tracking) on torch's number of
    threads: the cores torch was given, no more (numba's own default is every core)."""
    import numba

    numba.set_num_threads(max(1, min(torch.get_num_threads(), numba.config.NUMBA_NUM_THREADS)))


PRECISIONS = ("auto", "fp32", "bf16")


def _cpu_has_native_bf16() -> bool:
    """AVX512-BF16 or AMX-BF16 in the CPU flags (Linux). Without them oneDNN emulates bf16, which was
    2.7x slower than fp32 for a VGG16 training step on an AVX512 CPU without those flags."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    flags = set(line.split(":", 1)[1].split())
                    return bool(flags & {"avx512_bf16", "amx_bf16"})
    except OSError:
        pass
    return False


def pick_precision(preference: str, device: torch.device) -> str:
    """"fp32" or "bf16" for the network's convolutions; "auto": bf16 where the device computes it natively
    (CUDA with bf16 support, a CPU with AVX512-BF16 or AMX), else fp32."""
    if preference not in PRECISIONS:
        raise UserError(f"unknown --precision {preference!r}; expected one of {', '.join(PRECISIONS)}")
    if preference != "auto":
        return preference
    if device.type == "cuda":
        return "bf16" if torch.cuda.is_bf16_supported() else "fp32"
    return "bf16" if device.type == "cpu" and _cpu_has_native_bf16() else "fp32"


def inference_precision(asked: str | None, trained: str, device: torch.device) -> str:
    """The precision a trained network runs at: ``asked`` (auto, fp32, bf16), else the one it was trained at,
    a bf16-trained one falling back to fp32 where this device has no native bf16."""
    return pick_precision(asked or ("auto" if trained == "bf16" else trained), device)


def autocast(device: torch.device, precision: str):
    """The context the network's forward runs in: bf16 autocast, or a disabled one for fp32."""
    return torch.autocast(device.type, dtype=torch.bfloat16, enabled=precision == "bf16")


@contextlib.contextmanager
def cached_casts():
    """Within the block, autocast's bf16 copies of the weights are made once and reused by every forward's
    ``autocast`` (torch drops them whenever the outermost autocast context exits: at the end of every frame,
    where casting VGG16's weights again cost about 18 ms a stream on two cores, 40% of its bf16 forward).
    Inference loops only: the weights must not change inside the block (a copy made before a change would
    serve after it). The same numbers as without it; autocast's on/off state is not touched."""
    torch.autocast_increment_nesting()
    try:
        yield
    finally:
        if torch.autocast_decrement_nesting() == 0:
            torch.clear_autocast_cache()
