"""Data-parallel training under torchrun (gloo, 2 CPU processes launched by the test), against one process."""
import json
import os
import signal
import subprocess
import sys
import time

import pytest
import torch

from conftest import BENCH, ROOT
from darnn.distributed import World, world_from_env
from darnn.train import TrainConfig, train
from scenegen.errors import UserError

# fp32 on every CPU: auto picks bf16 where the CPU has it natively, whose roundings depend on how a batch is split
TINY = ["--model", "darnn", "--input", "rgb", "--width", "0.125", "--lr", "0.02", "--lr-step", "1000",
        "--device", "cpu", "--precision", "fp32", "--no-progress"]


def torchrun(*args, ranks=2, popen=False):
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", str(ranks),
           "--module", "benchmark.cli", *args]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    if popen:
        return subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                start_new_session=True)
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def _stat(pid: int) -> list[str] | None:
    """/proc/PID/stat's fields after the command name (state first, then the parent's pid); None once gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None


def _alive(pid: int) -> bool:
    fields = _stat(pid)
    return fields is not None and fields[0] != "Z"


def _descendants(pid: int) -> list[int]:
    """Every process below ``pid`` (from /proc): torchrun starts each rank in a session of its own, so killing
    the launcher's process group leaves the ranks running."""
    children: dict[int, list[int]] = {}
    for entry in filter(str.isdigit, os.listdir("/proc")):
        fields = _stat(int(entry))
        if fields is not None:
            children.setdefault(int(fields[1]), []).append(int(entry))
    found, todo = [], [pid]
    while todo:
        kids = children.get(todo.pop(), [])
        found += kids
        todo += kids
    return found


def _kill_all(proc: subprocess.Popen) -> list[int]:
    """SIGKILL the launcher and every rank at once, as a lost node would be, and wait until they are gone.
    Returns the ranks' pids (and those of what they started), found before the kill."""
    ranks = _descendants(proc.pid)
    os.killpg(proc.pid, signal.SIGKILL)
    for pid in ranks:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    proc.wait()
    deadline = time.time() + 60
    while time.time() < deadline and any(map(_alive, ranks)):
        time.sleep(0.05)
    return ranks


def weights(path):
    return torch.load(path, map_location="cpu", weights_only=False)["model"]


def test_world_from_the_environment():
    assert world_from_env({}) == World(0, 1, 0) and world_from_env({}).main
    w = world_from_env({"RANK": "3", "WORLD_SIZE": "4", "LOCAL_RANK": "1"})
    assert (w.rank, w.size, w.local_rank, w.main, w.distributed) == (3, 4, 1, False, True)
    with pytest.raises(UserError, match="do not fit together"):
        world_from_env({"RANK": "4", "WORLD_SIZE": "4"})


def test_two_ranks_of_batch_1_equal_one_process_of_batch_2(tmp_path, tiny_data):
    ddp = tmp_path / "ddp"
    out = torchrun("train", "--data", str(tiny_data), "--out", str(ddp), "--iterations", "4",
                   "--checkpoint-every", "1", "--batch", "1", *TINY).stdout
    assert out.count("trained darnn-rgb to iteration 4") == 1 and "2 ranks x batch 1" in out  # rank 0 alone prints
    one = train(TrainConfig(model="darnn", input="rgb", width=0.125, iterations=4, lr=0.02, lr_step=1000,
                            checkpoint_every=1, device="cpu", batch=2, precision="fp32"), tiny_data, tmp_path / "one",
                  progress=False)
    a, b = weights(ddp / "checkpoint.pt"), weights(tmp_path / "one" / "checkpoint.pt")
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=1e-4, atol=1e-6)
    losses = json.loads((ddp / "losses.json").read_text())
    assert losses["loss"] == pytest.approx(one["losses"], rel=1e-4)
    # both ranks held the same weights, bit for bit, after every step
    steps = losses["rank_weight_digests"]
    assert [s["iteration"] for s in steps] == [1, 2, 3, 4]
    assert all(len(s["digests"]) == 2 and s["digests"][0] == s["digests"][1] for s in steps)
    cfg = json.loads((ddp / "train_config.json").read_text())
    assert (cfg["ranks"], cfg["batch"], cfg["effective_batch"]) == (2, 1, 2)
    assert one["effective_batch"] == 2 and one["ranks"] == 1
    # a batch-1 single process draws slot 0's clips only: not the same run
    single = train(TrainConfig(model="darnn", input="rgb", width=0.125, iterations=4, lr=0.02, lr_step=1000,
                               checkpoint_every=4, device="cpu"), tiny_data, tmp_path / "single", progress=False)
    assert single["losses"][1:] != pytest.approx(one["losses"][1:], rel=1e-4)


def test_a_killed_two_rank_run_resumes_to_the_same_weights(tmp_path, tiny_data):
    args = ["train", "--data", str(tiny_data), "--iterations", "12", "--checkpoint-every", "3", *TINY]
    torchrun(*args, "--out", str(tmp_path / "full"))
    part = tmp_path / "part"
    proc = torchrun(*args, "--out", str(part), popen=True)
    deadline = time.time() + 300
    while time.time() < deadline and not (part / "checkpoint.pt").is_file() and proc.poll() is None:
        time.sleep(0.01)
    ranks = _kill_all(proc)  # the ranks too: left running, they had finished the run into part/ beside the resume
    assert len(ranks) >= 2 and not any(map(_alive, ranks))  # the two ranks (and what they started), gone
    done = torch.load(part / "checkpoint.pt", weights_only=False)["iteration"]
    assert 3 <= done < 12  # killed part-way
    torchrun(*args, "--out", str(part), "--resume")
    full = json.loads((tmp_path / "full" / "losses.json").read_text())
    resumed = json.loads((part / "losses.json").read_text())
    assert all(s["digests"][0] == s["digests"][1] for s in resumed["rank_weight_digests"])  # ranks agree, bitwise
    # The resumed run follows the uninterrupted one to float rounding, not to the bit (max 1.5e-8-3e-8 after
    # 9 steps, the losses equal to the last digit but for the last step's 1e-7). It is the data-parallel
    # run's: one process resumes DA-RNN and GRU-RNN bit for bit (test_train; also with this test's
    # settings, rgb at the default width of the states, stopped at iteration 3); two uninterrupted runs
    # agree bit for bit; the gap opens at the first step after the resume (momentum buffers 1e-10 apart),
    # kill or stop_at alike; MKL_CBWR does not close it, nor one DDP bucket for all the gradients (a
    # resumed process builds its buckets afresh: not that), nor the DA-RU's eager ops (DARNN_FUSED=0), nor
    # leaving out rank 1's reseeding and rank 0's TensorBoard pictures at checkpoints; a two-rank GRU-RNN
    # resumes with a gap too (4e-9). Why is not known. A wrong sampler state would give other clips, and
    # other losses.
    a, b = weights(tmp_path / "full" / "checkpoint.pt"), weights(part / "checkpoint.pt")
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=1e-5, atol=1e-7)
    assert resumed["loss"] == pytest.approx(full["loss"], rel=1e-6, abs=0)
    assert resumed["loss"][:done] == full["loss"][:done]  # the killed run's part, from its checkpoint


def test_darnn_bench_run_under_torchrun_trains_on_both_ranks_and_writes_once(tmp_path):
    data, out = tmp_path / "data", tmp_path / "results"
    proc = torchrun("run", "--input", "depth", "--preset", "smoke", "--data", str(data), "--out", str(out),
                    "--no-progress")
    assert proc.stdout.count("preset smoke:") == 1 and proc.stdout.count("does not exist: rendering") == 1
    assert proc.stdout.count("results.json") == 1  # rank 0 alone evaluates and writes
    results = json.loads((out / "results.json").read_text())
    assert (results["ranks"], results["batch"], results["effective_batch"]) == (2, 1, 2)
    assert set(results["cells"]) == {"fcn-depth", "darnn-depth"}
    for cell in results["cells"].values():
        assert (cell["train_config"]["ranks"], cell["train_config"]["effective_batch"]) == (2, 2)
        digests = json.loads((out / "train" / f"{cell['model']}-depth" / "seed0" / "losses.json").read_text())
        assert all(d["digests"][0] == d["digests"][1] for d in digests["rank_weight_digests"])
    # a single process may not reuse the 2-rank cells: they were made with another world size
    single = subprocess.run([*BENCH, "run", "--input", "depth",
                             "--preset", "smoke", "--data", str(data), "--out", str(out), "--no-progress"],
                            cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert single.returncode == 2 and "made with other settings" in single.stderr
