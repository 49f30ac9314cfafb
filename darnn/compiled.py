"""Fused kernels: pure torch functions compiled by ``torch.compile`` (inductor), kept precompiled on disk.

On a CPU, per-pixel and per-voxel work written as eager torch ops is memory bound: every op is one
pass over arrays of 10^5-10^7 elements. Compiled, a function's elementwise ops, gathers and
reductions become a few fused loops. ``Fused(fn)`` calls the compiled ``fn`` with dynamic shapes (one
compilation serves every image and batch size).

Compiling is slow: inductor's own disk cache skips code generation in later processes, but every process
still traces each kernel again (about 40 s for KinectFusion's nine on two loaded cores, 3-4 minutes cold),
which dominated a short video. So each kernel is also compiled ahead of time
(``torch.compile(...).aot_compile``) on its first call and saved, guards and bytecode included, under
``kernel_cache_dir()``: a later process loads it in milliseconds, after a one-time import of inductor's
runtime. Float arguments (a voxel size, a truncation distance) reach a precompiled kernel as 0-d float32
tensors, so one artifact serves every value (specialised on the float, each new voxel size cost a
compilation of minutes). An artifact is keyed by what its guards depend on (the darnn package's source,
torch and Python versions, the CPU's instruction-set flags, grad mode, each tensor argument's dtype,
device, rank, contiguity and which sizes are 0 or 1, and the other arguments' values: bools, strings,
and ints but those a kernel declares dynamic (``Fused.dynamic``), which are symbols in the artifact;
sizes that happen to be equal in the first call are not assumed equal), so a call whose
arguments fit no saved artifact makes its own. A key may hold several artifacts (``-<key>.bin``, ``-<key>.1.bin``,
...): inductor can still guard on a size range it chose code by (a sum over more than 4096 elements gets a
more accurate accumulator, so ICP's normal equations at a coarse pyramid level, under 4096 points, and at the
finer ones need two), and a call whose guards no saved artifact passes makes the next one, up to
``MAX_ALTERNATES``. Where an artifact cannot be made (a graph break), or the alternates run out, the call runs the
just-in-time compiled kernel as before; where compilation is unavailable or
fails (no C++ compiler, an unsupported device), ``fn`` runs eagerly, with one warning.
``DARNN_FUSED=0`` switches every fused kernel off (eager ops, same results to float rounding);
``DARNN_PRECOMPILED=0`` keeps them compiled just in time only; ``DARNN_KERNEL_CACHE`` moves the cache.
"""
from __future__ import annotations

import contextlib
import functools
import hashlib
import importlib
import inspect
import json
import logging
import os
import platform
import re
import shutil
import sys
import warnings
from pathlib import Path

import torch

from .device import match_numba_threads

log = logging.getLogger("darnn.compiled")
ARTIFACT_VERSION = 2  # bump when the key or the saved form changes
MAX_ALTERNATES = 4  # artifacts one key may hold (guard regimes); calls that fit none beyond run just in time
_MISSING = object()


def enabled() -> bool:
    return os.environ.get("DARNN_FUSED", "1") != "0"


def precompiled_enabled() -> bool:
    return os.environ.get("DARNN_PRECOMPILED", "1") != "0"


def cpu_kernels_enabled() -> bool:
    """Whether kernels with a CPU implementation of their own (``Fused(fn, cpu=...)``) run it on CPU tensors."""
    return os.environ.get("DARNN_CPU_KERNELS", "1") != "0"


def _on_cpu(args: tuple, kwargs: dict) -> bool:
    """Every tensor argument on the CPU and none needing a gradient (the CPU kernels compute no backward)."""
    tensors = [a for a in (*args, *kwargs.values()) if isinstance(a, torch.Tensor)]
    grad = torch.is_grad_enabled()
    return all(t.device.type == "cpu" and not (grad and t.requires_grad) for t in tensors)


@functools.cache
def _cpu_flags() -> str:
    """The CPU's instruction-set flags (inductor's C++ is built for them: an artifact from another CPU model
    could use instructions this one lacks)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith(("flags", "Features")):
                return " ".join(sorted(line.split(":", 1)[1].split()))
    except OSError:
        pass
    return platform.processor()


def kernel_cache_dir() -> Path:
    """Where precompiled kernels are kept: ``DARNN_KERNEL_CACHE``, else ~/.cache/darnn/kernels, one folder per
    torch version, Python version and CPU."""
    root = Path(os.environ.get("DARNN_KERNEL_CACHE") or Path.home() / ".cache" / "darnn" / "kernels")
    machine = hashlib.sha256(f"{platform.machine()} {_cpu_flags()}".encode()).hexdigest()[:12]
    return root / f"torch{torch.__version__}-py{sys.version_info[0]}{sys.version_info[1]}-{machine}"


def _compiler_identity() -> list | None:
    """The C++ compiler inductor builds with (its default: $CXX, else g++): path, size and mtime; None if absent."""
    path = shutil.which(os.environ.get("CXX") or "g++")
    if path is None:
        return None
    st = os.stat(path)
    return [os.path.realpath(path), st.st_size, int(st.st_mtime)]


def _isa_candidates() -> list[str] | None:
    """The vector ISAs inductor would probe on this x86 CPU (those whose flags it reports); None elsewhere or
    where inductor's internals are not as expected (then nothing is recorded and inductor probes as usual)."""
    if platform.machine() not in ("x86_64", "AMD64"):
        return None
    try:
        from torch._inductor import cpu_vec_isa

        flags = cpu_vec_isa.x86_isa_checker()
        return [str(isa) for isa in cpu_vec_isa.supported_vec_isa_list
                if all(f in flags for f in str(isa).split())]
    except (ImportError, AttributeError):
        return None


def _isa_record_path() -> Path:
    return kernel_cache_dir() / "vec-isa.json"


@functools.cache
def _isas_known_good() -> bool:
    """Whether an earlier process with this cache (one CPU, torch and Python) found every candidate ISA
    building and loading, with the same compiler."""
    try:
        record = json.loads(_isa_record_path().read_text())
    except (OSError, ValueError):
        return False
    cands = _isa_candidates()
    return (cands is not None and record.get("candidates") == cands and record.get("valid") == cands
            and record.get("compiler") == _compiler_identity())


def _record_isas() -> None:
    """Keep what inductor's probe found in this process (once it has probed) for later processes."""
    if _isas_known_good():
        return
    try:
        from torch._inductor import cpu_vec_isa

        if not cpu_vec_isa.valid_vec_isa_list.cache_info().currsize:  # not probed in this process
            return
        valid = [str(isa) for isa in cpu_vec_isa.valid_vec_isa_list()]
    except (ImportError, AttributeError):
        return
    cands = _isa_candidates()
    if cands is None:
        return
    path = _isa_record_path()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps({"candidates": cands, "valid": valid, "compiler": _compiler_identity()}))
        os.replace(tmp, path)
    except OSError:
        pass


@contextlib.contextmanager
def _isa_probe_skipped():
    """Loading a saved kernel makes inductor probe each vector ISA the CPU reports, per process: it builds a
    test library (cached) and dlopens it in a child Python, about 0.5 s of a short command's warm-up. The
    answer depends on the CPU, torch and the compiler only, so once a process has seen every candidate pass,
    later ones tell inductor so (``cpp.vec_isa_ok``, only while loading: just-in-time compilations keep
    their cache keys). ``TORCHINDUCTOR_VEC_ISA_OK`` set by the user decides on its own."""
    from torch._inductor import config as inductor_config

    if inductor_config.cpp.vec_isa_ok is None and _isas_known_good():
        with inductor_config.patch({"cpp.vec_isa_ok": True}):
            yield
    else:
        yield
        _record_isas()


def _as_tensor(value):
    """A float argument as a 0-d float32 tensor (the kernel's input, not a constant compiled into it); the
    rest as it is. A 0-d float32 tensor takes part in type promotion as a Python float does (int64 ->
    float32, float32 -> float32, float64 -> float64); the value is rounded to float32 (what a float32
    kernel computes with anyway). 0-d float64 inputs would make inductor turn them back into Python
    scalars, which an ahead-of-time compilation cannot do (TensorifyScalarRestartAnalysis)."""
    return torch.tensor(value, dtype=torch.float32) if type(value) is float else value


def _describe(value) -> str | None:
    """What a compiled kernel's guards may depend on in one argument; None for a kind not described."""
    if isinstance(value, torch.Tensor):
        sizes = "".join("0" if s == 0 else "1" if s == 1 else "n" for s in value.shape)
        return f"T{value.dtype}:{value.device.type}:{sizes}:{int(value.is_contiguous())}:{int(value.requires_grad)}"
    if value is None or isinstance(value, (bool, int, float, str)):
        return repr(value)
    if isinstance(value, (tuple, list)):
        parts = [_describe(v) for v in value]
        return None if any(p is None for p in parts) else f"{type(value).__name__}({','.join(parts)})"
    return None


@functools.cache
def package_digest() -> str:
    """sha256 of every module of the darnn package: a kernel calls helpers in other functions and modules,
    so any change to the package's code retires every artifact (they are made again on first use)."""
    h = hashlib.sha256()
    root = Path(__file__).resolve().parent
    for f in sorted(root.rglob("*.py")):
        h.update(str(f.relative_to(root)).encode() + b"\0" + f.read_bytes())
    return h.hexdigest()


@functools.cache
def _parameter_names(fn) -> tuple[str, ...]:
    return tuple(inspect.signature(fn).parameters)


def call_key(fn, args: tuple, kwargs: dict, dynamic: tuple[str, ...] = ()) -> str | None:
    """A short hash naming the artifact that serves this call of ``fn``; None where an argument is of a kind
    the key cannot describe (then the call is compiled just in time). Int arguments named in ``dynamic``
    count by kind, not value (the artifact takes them as symbols)."""
    names = _parameter_names(fn) if dynamic else ()
    # a dynamic int as its kind only ("int": no value's repr reads so)
    describe = lambda name, v: "int" if name in dynamic and type(v) is int else _describe(v)  # noqa: E731
    described = ([describe(names[i] if dynamic else None, a) for i, a in enumerate(args)]
                 + [describe(k, v) for k, v in sorted(kwargs.items())])
    if any(d is None for d in described):
        return None
    parts = described[:len(args)] + [f"{k}={d}" for k, d in zip(sorted(kwargs), described[len(args):])]
    text = "|".join([str(ARTIFACT_VERSION), fn.__module__, fn.__qualname__, package_digest(), torch.__version__,
                     str(torch.is_grad_enabled()), *parts])
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def _signature(value):
    """A hashable stand-in for ``_describe(value)``, cheaper to make (no strings, no hashing): two values with
    equal signatures have equal descriptions. None for a kind not described."""
    if isinstance(value, torch.Tensor):
        return (value.dtype, value.device.type, tuple(s if s < 2 else 2 for s in value.shape),
                value.is_contiguous(), value.requires_grad)
    if value is None or isinstance(value, (bool, int, str)):
        return (type(value), value)
    if isinstance(value, float):
        return (float, repr(value))  # -0.0 == 0.0, but their reprs (and so their keys) differ
    if isinstance(value, (tuple, list)):
        parts = tuple(_signature(v) for v in value)
        return None if any(p is None for p in parts) else (type(value), parts)
    return None


def _guards_pass(compiled, args: tuple, kwargs: dict) -> bool:
    """Whether a precompiled kernel's guards accept the call (True where it cannot tell: the call decides)."""
    check = getattr(compiled, "guard_check", None)
    return True if check is None else bool(check(*args, **kwargs))


def _call_guarded(compiled, args: tuple, kwargs: dict, check_first: bool):
    """A precompiled kernel's result, or _MISSING where its guards reject the call (checked first, or found by
    the error the call raises)."""
    if check_first and not _guards_pass(compiled, args, kwargs):
        return _MISSING
    try:
        return compiled(*args, **kwargs)
    except RuntimeError as e:
        if "GuardManager check failed" not in str(e):
            raise
        return _MISSING


class Fused:
    """``Fused(fn)``, or ``Fused.dynamic("n", ...)(fn)``: int arguments of those names (a sample count, an
    image or grid size used only in arithmetic) are symbols in the precompiled artifact, so one serves
    every value; other ints (a filter radius that unrolls a loop) are constants, one artifact per value.

    ``cpu="module:function"`` (``Fused.on_cpu(...)``, or ``Fused.dynamic(..., cpu=...)``): a function of the
    same arguments and results that serves calls whose tensors are all on the CPU instead of the compiled
    kernel (numba kernels, ``darnn.kinfu.cpu_kernels``: loading them imports no compiler), imported on the
    first such call; ``DARNN_CPU_KERNELS=0`` leaves CPU calls to the compiled kernel."""

    def __init__(self, fn, dynamic: tuple[str, ...] = (), cpu: str | None = None):
        self.fn = fn
        self.dynamic_ints = tuple(dynamic)
        self.cpu = cpu
        self._cpu_fn = None
        self._compiled = None
        self._failed = False
        self._precompiled: dict[str, list] = {}  # key -> its artifacts loaded or made so far
        self._closed: set[str] = set()  # keys that can hold no further artifact (made none, or MAX_ALTERNATES)
        self._last: dict[str, int] = {}  # key -> the artifact that served its last call
        self._keys: dict[tuple, str | None] = {}  # the arguments' signatures -> call_key's answer
        functools.update_wrapper(self, fn)

    @classmethod
    def dynamic(cls, *names: str, cpu: str | None = None):
        return lambda fn: cls(fn, names, cpu)

    @classmethod
    def on_cpu(cls, cpu: str):
        return lambda fn: cls(fn, (), cpu)

    @property
    def available(self) -> bool:
        """Whether calls run compiled (as far as is known before the first one)."""
        return enabled() and not self._failed

    def __call__(self, *args, **kwargs):
        if self.available:
            if self.cpu is not None and cpu_kernels_enabled() and _on_cpu(args, kwargs):
                fn = self._cpu_kernel()
                match_numba_threads()  # (thread-local in numba, and torch's may have changed since)
                return fn(*args, **kwargs)
            if precompiled_enabled():
                out = self._call_precompiled(args, kwargs)
                if out is not _MISSING:
                    return out
            try:
                if self._compiled is None:
                    self._compiled = torch.compile(self.fn, dynamic=True)
                return self._compiled(*args, **kwargs)
            except Exception as e:  # the eager function computes the same
                self._failed = True
                warnings.warn(f"{self.fn.__qualname__}: compiled kernel unavailable ({type(e).__name__}: "
                              f"{str(e)[:200]}); running eager torch ops", RuntimeWarning, stacklevel=2)
        return self.fn(*args, **kwargs)

    def _cpu_kernel(self):
        if self._cpu_fn is None:
            module, name = self.cpu.split(":")
            self._cpu_fn = getattr(importlib.import_module(module), name)
        return self._cpu_fn

    def artifact_path(self, key: str, alternate: int = 0) -> Path:
        name = re.sub(r"[^A-Za-z0-9_.]", "_", f"{self.fn.__module__}.{self.fn.__qualname__}")
        return kernel_cache_dir() / f"{name}-{key}{f'.{alternate}' if alternate else ''}.bin"

    def _call_precompiled(self, args: tuple, kwargs: dict):
        args, kwargs = tuple(_as_tensor(a) for a in args), {k: _as_tensor(v) for k, v in kwargs.items()}
        # call_key hashes text made from every argument (0.1 ms a call); a KinectFusion frame makes ~20
        # calls with a handful of distinct signatures, so its answer is kept per signature
        sig = self._call_signature(args, kwargs)
        key = self._keys.get(sig, _MISSING) if sig is not None else _MISSING
        if key is _MISSING:
            key = call_key(self.fn, args, kwargs, self.dynamic_ints)
            if sig is not None:
                self._keys[sig] = key
        if key is None:
            return _MISSING
        alts = self._precompiled.setdefault(key, [])
        last = self._last.get(key, 0)
        for i in ([last] + [j for j in range(len(alts)) if j != last]) if alts else []:
            # one artifact (the common case) checks its own guards; among several, a failed check is cheaper
            # than the error a rejected call raises
            out = _call_guarded(alts[i], args, kwargs, check_first=len(alts) > 1)
            if out is not _MISSING:
                self._last[key] = i
                return out
        # no artifact of this key so far fits the call (a size range or relation its guards assumed): the next
        # saved one, else a new one
        compiled = self._next_alternate(key, alts, args, kwargs)
        if compiled is None:
            return _MISSING
        self._last[key] = len(alts) - 1
        return compiled(*args, **kwargs)

    def _next_alternate(self, key: str, alts: list, args: tuple, kwargs: dict):
        """Load the key's saved artifacts after those in ``alts`` until one passes the call's guards, else make
        the next (appended to ``alts``); None where none can be (a graph break, MAX_ALTERNATES reached)."""
        while key not in self._closed and len(alts) < MAX_ALTERNATES:
            compiled = self._load_or_build(key, args, kwargs, len(alts))
            if compiled is None:
                self._closed.add(key)
                break
            alts.append(compiled)
            if _guards_pass(compiled, args, kwargs):
                return compiled
        log.debug("%s: no precompiled kernel fits this call; compiling it just in time", self.fn.__qualname__)
        return None

    def _call_signature(self, args: tuple, kwargs: dict) -> tuple | None:
        """What call_key depends on in this call, as ``_signature``s (dynamic ints by kind only); None where
        call_key would find an argument it cannot describe."""
        names = _parameter_names(self.fn) if self.dynamic_ints else ()
        sig = lambda name, v: int if name in self.dynamic_ints and type(v) is int else _signature(v)  # noqa: E731
        parts = [sig(names[i] if i < len(names) else None, a) for i, a in enumerate(args)]
        parts += [(k, sig(k, v)) for k, v in sorted(kwargs.items())]
        if None in parts[:len(args)] or any(p[1] is None for p in parts[len(args):]):
            return None
        return (torch.is_grad_enabled(), len(args), *parts)

    def _load_or_build(self, key: str, args: tuple, kwargs: dict, alternate: int = 0):
        """The key's artifact number ``alternate``: loaded when saved (its guards may not fit this call),
        else made from this call and saved; None when it cannot be made."""
        path = self.artifact_path(key, alternate)
        if path.is_file():
            try:
                with open(path, "rb") as f, _isa_probe_skipped():
                    return torch.compiler.load_compiled_function(f, f_globals=self.fn.__globals__)
            except Exception as e:  # a torn or foreign file: made again
                log.warning("%s: unreadable precompiled kernel %s (%s); compiling it again", self.fn.__qualname__,
                            path, type(e).__name__)
        try:
            # no duck sizing: two sizes equal by chance in this call must not become a guard every later call
            # fails (floats arrive as 0-d tensors, _as_tensor; a float nested in a tuple, which an ahead-of-time
            # compilation cannot restart its analysis on, leaves that call to the just-in-time kernel)
            from torch.fx.experimental import _config as fx_config

            with fx_config.patch(use_duck_shape=False):
                compiled = torch.compile(self.fn, dynamic=True, fullgraph=True).aot_compile((args, kwargs))
            _record_isas()
        except Exception as e:  # a graph break, or no compiler: the just-in-time path decides
            log.debug("%s: no precompiled kernel (%s: %s)", self.fn.__qualname__, type(e).__name__, str(e)[:200])
            return None
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
            compiled.save_compiled_function(str(tmp))
            os.replace(tmp, path)
        except Exception as e:  # a read-only home: this process keeps the artifact in memory
            log.warning("%s: precompiled kernel not saved to %s (%s: %s)", self.fn.__qualname__, path,
                        type(e).__name__, str(e)[:200])
        return compiled
