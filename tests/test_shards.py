"""Sharded rendering (`scenegen render --shard K/N`) and `scenegen merge`, end to end in subprocesses."""
import shutil

import pytest

from conftest import run_cli, tree_digest
from scenegen.shards import Shard, ShardError, parse_shard

ARGS = ["render", "--scenes", "5", "--frames", "2", "--width", "64", "--height", "48", "--no-progress",
        "--workers", "1"]


def test_shard_specs():
    assert parse_shard("1/4") == Shard(1, 4) and Shard(1, 4).scenes(10) == [1, 5, 9]
    assert parse_shard("0/1").scenes(3) == [0, 1, 2]
    # Slurm numbers array tasks from --array's first id (here 1-4): shard = id - min
    slurm = {"SLURM_ARRAY_TASK_ID": "3", "SLURM_ARRAY_TASK_MIN": "1", "SLURM_ARRAY_TASK_COUNT": "4"}
    assert parse_shard("auto", env=slurm) == Shard(2, 4)
    assert parse_shard("auto", env={**slurm, "SLURM_ARRAY_TASK_ID": "7", "SLURM_ARRAY_TASK_STEP": "2",
                                    "SLURM_ARRAY_TASK_MIN": "1"}) == Shard(3, 4)
    assert parse_shard("auto", 8, env={"JOB_COMPLETION_INDEX": "5"}) == Shard(5, 8)
    bad = [("4/4", 0, {}, "K must be in 0..3"), ("-1/4", 0, {}, "K must be in 0..3"), ("1/0", 0, {}, ">= 1"),
           ("a/4", 0, {}, "must be an integer"), ("1-4", 0, {}, "expected K/N"),
           ("1/4", 3, {}, "disagrees with --shard-count 3"),
           ("auto", 0, {}, "neither SLURM_ARRAY_TASK_ID"),
           ("auto", 0, {"JOB_COMPLETION_INDEX": "0"}, "needs --shard-count"),
           ("auto", 2, {"JOB_COMPLETION_INDEX": "2"}, "K must be in 0..1")]
    for spec, count, env, message in bad:
        with pytest.raises(ShardError, match=message):
            parse_shard(spec, count, env=env)


def _ok(*args):
    proc = run_cli(*args)
    assert proc.returncode == 0, proc.stderr
    return proc


def _error(*args) -> str:
    proc = run_cli(*args)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and lines[0].startswith("scenegen: error: "), proc.stderr
    return lines[0]


def test_shards_in_separate_or_shared_folders_merge_to_the_unsharded_bytes(tmp_path):
    ref = tmp_path / "ref"
    _ok(*ARGS, "--out", str(ref))
    a, b = tmp_path / "a", tmp_path / "b"
    out = _ok(*ARGS, "--out", str(a), "--shard", "0/2").stdout
    assert "shard 0/2 of" in out and "scenegen merge" in out
    _ok(*ARGS, "--out", str(b), "--shard", "1/2")
    assert sorted(p.name for p in (a / "scenes").iterdir()) == ["scene_0000", "scene_0002", "scene_0004"]
    assert not (a / "dataset.json").exists()
    shards_before = tree_digest(a), tree_digest(b)

    # A missing shard, overlapping shards and a shard of other settings: one line, exit 2, shards kept.
    merged = tmp_path / "merged"
    assert "2 of 5 scenes are in none of the shards" in _error("merge", str(merged), str(a))
    assert "(shard 1/2 not finished?)" in _error("merge", str(merged), str(a))
    twin = tmp_path / "twin"
    shutil.copytree(b, twin)
    assert "overlapping shards" in _error("merge", str(merged), str(a), str(b), str(twin))
    other = tmp_path / "other"
    _ok(*ARGS, "--frames", "3", "--out", str(other), "--shard", "1/2")
    assert "made with other settings" in _error("merge", str(merged), str(a), str(other))
    assert "holds no scenegen shard" in _error("merge", str(merged), str(a), str(tmp_path))
    assert not merged.exists()
    assert (tree_digest(a), tree_digest(b)) == shards_before

    out = _ok("merge", str(merged), str(a), str(b), "--no-progress").stdout
    assert "merged 5 scenes from 2 folders (5 copied)" in out
    assert tree_digest(merged) == tree_digest(ref)
    assert (tree_digest(a), tree_digest(b)) == shards_before  # the shards are only read

    # Three shards sharing one folder, then merged in place (or by render without --shard).
    shared = tmp_path / "shared"
    for k in range(3):
        _ok(*ARGS, "--out", str(shared), "--shard", f"{k}/3")
    assert sorted(p.name for p in (shared / ".scenegen-shards").iterdir()) == ["0-of-3.json", "1-of-3.json",
                                                                               "2-of-3.json"]
    assert "(0 copied)" in _ok("merge", str(shared), "--no-progress").stdout
    assert tree_digest(shared) == tree_digest(ref)
    # A shard rendered again on the merged dataset changes nothing.
    assert "all 1 scenes already rendered" in _ok(*ARGS, "--out", str(shared), "--shard", "2/3").stdout
    assert tree_digest(shared) == tree_digest(ref)
    # Shards gathered into one folder by hand (rsync): `render` without --shard finds every scene, writes the header.
    gathered = tmp_path / "gathered"
    shutil.copytree(a, gathered)
    for scene in (b / "scenes").iterdir():
        shutil.copytree(scene, gathered / "scenes" / scene.name)
    assert "all 5 scenes already rendered" in _ok(*ARGS, "--out", str(gathered)).stdout
    assert tree_digest(gathered) == tree_digest(ref)


def test_bad_shard_arguments_write_nothing(tmp_path):
    out = tmp_path / "never"
    assert "K must be in 0..3" in _error(*ARGS, "--out", str(out), "--shard", "4/4")
    assert "neither SLURM_ARRAY_TASK_ID" in _error(*ARGS, "--out", str(out), "--shard", "auto")
    assert "--shard-count needs --shard" in _error(*ARGS, "--out", str(out), "--shard-count", "2")
    assert "does not exist" in _error("merge", str(out), str(tmp_path / "nowhere"))
    assert list(tmp_path.iterdir()) == []


def test_the_scheduler_examples_agree_with_their_shard_counts():
    import re

    import yaml

    from conftest import ROOT

    job = yaml.safe_load((ROOT / "examples" / "k8s" / "render-indexed-job.yaml").read_text())
    cmd = job["spec"]["template"]["spec"]["containers"][0]["command"]
    assert job["spec"]["completionMode"] == "Indexed"
    assert cmd[cmd.index("--shard") + 1] == "auto"
    assert int(cmd[cmd.index("--shard-count") + 1]) == job["spec"]["completions"]
    env = {"JOB_COMPLETION_INDEX": str(job["spec"]["completions"] - 1)}
    assert parse_shard("auto", int(cmd[cmd.index("--shard-count") + 1]), env=env).index == job["spec"]["completions"] - 1
    sbatch = (ROOT / "examples" / "slurm" / "render_array.sbatch").read_text()
    first, last = map(int, re.search(r"--array=(\d+)-(\d+)", sbatch).groups())
    env = {"SLURM_ARRAY_TASK_ID": str(last), "SLURM_ARRAY_TASK_MIN": str(first),
           "SLURM_ARRAY_TASK_COUNT": str(last - first + 1)}
    assert parse_shard("auto", env=env) == Shard(last - first, last - first + 1)
