"""Choosing the headless OpenGL platform (EGL or OSMesa) for pyrender.

PyOpenGL binds its platform when ``OpenGL`` is first imported, so the choice
must be made (``activate``) before pyrender is imported in a process. The main
process never imports pyrender: it probes each platform in a short-lived
subprocess and hands the winner to its render workers.
"""
from __future__ import annotations

import os
import subprocess
import sys

from .errors import UserError

PLATFORMS = ("egl", "osmesa")
CHOICES = ("auto",) + PLATFORMS

#: Debian packages each platform needs on a machine without a GPU driver.
DEBIAN_PACKAGES = {"egl": ("libegl1", "libgl1-mesa-dri"), "osmesa": ("libosmesa6",)}


class GLUnavailable(UserError, RuntimeError):
    """No usable OpenGL platform."""


_PROBE = (
    "import pyrender, numpy, trimesh\n"
    "r = pyrender.OffscreenRenderer(8, 8)\n"
    "s = pyrender.Scene()\n"
    "s.add(pyrender.Mesh.from_trimesh(trimesh.creation.box((1, 1, 1))))\n"
    "p = numpy.eye(4); p[2, 3] = 3\n"
    "s.add(pyrender.IntrinsicsCamera(8, 8, 4, 4), pose=p)\n"
    "c, d = r.render(s)\n"
    "assert d.max() > 0, 'empty depth'\n"
    "r.delete()\n"
)


def probe(platform: str, timeout: float = 120.0) -> str | None:
    """Render a tiny scene with ``platform`` in a subprocess; None if it works, else the reason."""
    env = dict(os.environ, PYOPENGL_PLATFORM=platform)
    try:
        proc = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return f"probe timed out after {timeout:.0f} s"
    if proc.returncode == 0:
        return None
    lines = [ln.strip() for ln in proc.stderr.strip().splitlines() if ln.strip()]
    return lines[-1] if lines else f"exit code {proc.returncode}"


def resolve(choice: str) -> str:
    """The platform to render with for ``--gl choice``; raises GLUnavailable naming the packages to install."""
    if choice not in CHOICES:
        raise ValueError(f"unknown --gl {choice!r}; expected one of {', '.join(CHOICES)}")
    candidates = PLATFORMS if choice == "auto" else (choice,)
    reasons = []
    for platform in candidates:
        reason = probe(platform)
        if reason is None:
            return platform
        reasons.append(f"{platform}: {reason}")
    packages = " ".join(p for c in candidates for p in DEBIAN_PACKAGES[c])
    raise GLUnavailable(f"no working OpenGL platform ({'; '.join(reasons)}); "
                        f"install the Debian packages: apt-get install {packages}")


def activate(platform: str) -> None:
    """Make this process render with ``platform``; must run before pyrender is imported."""
    if platform not in PLATFORMS:
        raise ValueError(f"unknown OpenGL platform {platform!r}")
    current = os.environ.get("PYOPENGL_PLATFORM")
    if "OpenGL" in sys.modules and current != platform:
        raise RuntimeError(f"OpenGL was already imported with platform {current!r}; cannot switch to {platform!r}")
    os.environ["PYOPENGL_PLATFORM"] = platform
