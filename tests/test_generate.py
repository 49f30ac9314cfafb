"""The render pool's watchdog: a worker that stops reporting frames is killed and its scene rendered again.
Stall limits of 15-30 s: a healthy 64x48 frame takes milliseconds, a loaded machine's first frame seconds."""
import os
import time
from pathlib import Path

import pytest

from scenegen import format as fmt
from scenegen.assets.library import select_assets
from scenegen.classes import classes
from scenegen.config import GeneratorConfig, RenderConfig
from scenegen.errors import UserError
from scenegen.generate import run_pool
from scenegen.worker import render_scene

MARKER = "SCENEGEN_TEST_STALL_MARKER"


def stall_once(index: int, write: bool = True) -> dict:
    """Scene 1 hangs the first time it is tried (the marker file records that try); then renders normally."""
    marker = Path(os.environ[MARKER])
    if index == 1 and not marker.exists():
        marker.write_text("stalled")
        time.sleep(3600)
    return render_scene(index, write)


def stall_always(index: int, write: bool = True) -> dict:
    time.sleep(3600)


def _setup(tmp_path, scenes):
    config = GeneratorConfig(scenes=scenes, frames=2, seed=0, render=RenderConfig(width=64, height=48))
    out = tmp_path / "ds"
    (out / fmt.SCENES_DIR).mkdir(parents=True)
    return config, select_assets(list(classes()), config.assets, False), out


def test_a_stuck_worker_is_restarted_and_every_scene_finishes(tmp_path, monkeypatch):
    monkeypatch.setenv(MARKER, str(tmp_path / "marker"))
    config, selection, out = _setup(tmp_path, 3)
    results = run_pool(config, selection, out, "egl", [0, 1, 2], 2, False, job=stall_once, stall_seconds=30, restarts=1)
    assert (tmp_path / "marker").is_file()  # scene 1 did stall once
    assert sorted(r["index"] for r in results) == [0, 1, 2]
    assert sorted(p.name for p in (out / fmt.SCENES_DIR).iterdir()) == ["scene_0000", "scene_0001", "scene_0002"]
    assert len(list((fmt.scene_dir(out, "scene_0001") / "color").iterdir())) == 2


def test_a_worker_stuck_every_time_is_a_user_error(tmp_path):
    config, selection, out = _setup(tmp_path, 1)
    t = time.monotonic()
    with pytest.raises(UserError, match="rendering stalled: no frame for 15 s, in 1 tries; .* again to resume"):
        run_pool(config, selection, out, "egl", [0], 1, False, job=stall_always, stall_seconds=15, restarts=0)
    assert time.monotonic() - t < 300  # the pool was killed, not waited for (start-up may take 120 s when loaded)
