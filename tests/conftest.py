"""Shared fixtures. Rendering tests use a real pyrender context (EGL, else OSMesa)."""
from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
# `make test` hands whole files to two processes (--dist loadfile) in collection order. The longest file
# (cold inductor compiles of every fused kernel: about 15 of the suite's 35 CPU minutes) goes first, so
# that it runs beside the rest instead of starting behind the first files and finishing last.
LONGEST_FIRST = ("test_compiled.py",)


def pytest_collection_modifyitems(config, items):
    items.sort(key=lambda item: item.path.name not in LONGEST_FIRST)  # stable: the rest keep their order

# The suite runs the fused kernels (darnn.compiled) as their eager torch functions: compiling them was
# nearly all of its time (tests/test_sparse.py: 450 s compiled, 7.5 s eager, in every test process and
# subprocess again). tests/test_compiled.py checks every fused kernel against its eager function and a
# compiled KinectFusion against an eager one end to end (the `compiled` fixture turns them back on).
os.environ.setdefault("DARNN_FUSED", "0")

if os.environ.get("PYTEST_XDIST_WORKER"):
    # `make test` runs two test processes on this 2-core machine: one thread each (and in the
    # subprocesses they start) instead of two contending threads per process
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)


@pytest.fixture
def compiled(monkeypatch):
    """Fused kernels compiled, precompiled on disk, as users run them (the suite runs them eagerly)."""
    monkeypatch.setenv("DARNN_FUSED", "1")
    monkeypatch.setenv("DARNN_PRECOMPILED", "1")


@pytest.fixture(scope="session")
def tiny_data(tmp_path_factory) -> Path:
    """A rendered 3-scene (one train, one test, one val) x 6-frame dataset at 64x48, shared by the training
    tests; read-only (copy it to change it)."""
    out = tmp_path_factory.mktemp("data") / "ds"
    proc = run_cli("render", "--scenes", "2", "--val-scenes", "1", "--frames", "6", "--width", "64", "--height", "48",
                   "--no-progress", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    return out


@pytest.fixture(scope="session")
def gl_platform() -> str:
    from scenegen import gl

    platform = gl.resolve(os.environ.get("SCENEGEN_GL", "auto"))
    gl.activate(platform)
    return platform


@pytest.fixture(scope="session")
def make_renderer(gl_platform):
    """Factory for FrameRenderers.

    They are left open: pyrender's EGL contexts share one display, and deleting
    one terminates it under the others. The process exit frees them.
    """
    from scenegen.render import FrameRenderer

    return FrameRenderer


SCENEGEN = [sys.executable, "-c", "from scenegen.cli import main; main()"]  # ``scenegen`` of this checkout


def run_cli(*args: str, timeout: float = 600, **kw) -> subprocess.CompletedProcess:
    """Run ``scenegen`` in a subprocess, as a user would."""
    return subprocess.run([*SCENEGEN, *args],
                          capture_output=True, text=True, timeout=timeout, cwd=kw.pop("cwd", ROOT), **kw)


BENCH = [sys.executable, "-c", "from benchmark.cli import main; main()"]  # ``darnn-bench`` of this checkout


def run_bench(*args: str, timeout: float = 900) -> subprocess.CompletedProcess:
    """Run ``darnn-bench`` in a subprocess, as a user would."""
    return subprocess.run([*BENCH, *args], capture_output=True, text=True, cwd=ROOT, timeout=timeout)


def tree_digest(root: Path) -> dict[str, str]:
    """{relative path: sha256} of every file under ``root``."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(Path(root).rglob("*")) if p.is_file()}


def mesh_in_world(obj) -> "trimesh.Trimesh":  # noqa: F821
    """The world-space mesh of a PlacedObject."""
    mesh = obj.asset.mesh()
    mesh.apply_scale(obj.scale)
    mesh.apply_transform(obj.pose)
    return mesh


@pytest.fixture
def rng():
    return np.random.default_rng(1234)
