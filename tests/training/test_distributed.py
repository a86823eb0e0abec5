"""Data-parallel training (core/training/distributed.py) with real torchrun processes on CPU (gloo).

Two processes with half the batch each compute the gradients of one process with the whole batch;
after steps with EMA updates and dead-code resets both ranks hold identical weights and codebooks;
the CLI trains a BEAT2-layout corpus under torchrun, records the world size, resumes with another
one, and the model generates.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from common import TINY_PRIOR, TINY_VAE
from speech_gestures.core.training.corpus import WindowSource, open_corpus
from speech_gestures.core.training.distributed import World, global_batches, rank_chunks
from synthetic_beat2 import build_corpus


HERE = Path(__file__).resolve().parent
TORCHRUN = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2"]


def _env() -> dict:
    return {**os.environ, "OMP_NUM_THREADS": "1"}


def _run(cmd: list[str], timeout: float = 600) -> subprocess.CompletedProcess:
    r = subprocess.run(cmd, env=_env(), capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, f"{' '.join(cmd)}\n{r.stdout[-2000:]}\n{r.stderr[-4000:]}"
    return r


@pytest.fixture(scope="module")
def windows(tmp_path_factory, shared_data) -> Path:
    """8 real, normalised training windows of the BEAT2 clip as one .npy."""
    tmp = tmp_path_factory.mktemp("ddp_windows")
    c = open_corpus(shared_data / "beat2", tmp / "cache", progress=False)
    rows = c.windows("train", 64, 10, 0.85, mirror=False)
    rows = rows[np.random.default_rng(0).choice(len(rows), 8, replace=False)]
    path = tmp / "windows.npy"
    np.save(path, WindowSource(c, c.normalizer(0.85, False), 64).batch(rows)["features"])
    return path


def _steps(windows: Path, out: Path, nproc: int, steps: int, threshold: float, micro: int = 0) -> list[dict]:
    args = [str(HERE.parent / "support" / "ddp_step_worker.py"), str(windows), str(out), str(steps), str(threshold), str(micro)]
    _run((TORCHRUN if nproc > 1 else [sys.executable]) + args)
    return [load_file(str(out / f"rank{r}.safetensors")) for r in range(nproc)]


def test_global_batches_are_the_same_whatever_the_world_size():
    one = list(global_batches(10, 4, torch.Generator().manual_seed(3), 1))
    two = list(global_batches(10, 4, torch.Generator().manual_seed(3), 2))
    assert [b.tolist() for b in one] == [b.tolist() for b in two]
    # the shares of the ranks make up the global batch; weights give the global mean
    for b in one:
        parts = [rank_chunks(b, World(r, 3), micro_batch=1) for r in range(3)]
        assert sorted(np.concatenate([c for p in parts for c, _ in p]).tolist()) == sorted(b.tolist())
        assert len({len(p) for p in parts}) == 1  # as many forwards on every rank
        assert sum(w for p in parts for _, w in p) == pytest.approx(3.0)
    # a last batch smaller than the world is dropped: every rank needs a window
    assert [len(b) for b in global_batches(9, 4, torch.Generator(), 2)] == [4, 4]


@pytest.mark.slow  # trains
def test_two_ranks_give_the_gradients_and_codebook_of_one_process(windows, tmp_path):
    one = _steps(windows, tmp_path / "one", 1, 3, threshold=0.0)[0]
    acc = _steps(windows, tmp_path / "acc", 1, 3, threshold=0.0, micro=3)[0]  # gradient accumulation
    r0, r1 = _steps(windows, tmp_path / "two", 2, 3, threshold=0.0)
    assert any(name.startswith("grad.") for name in one), sorted(one)  # the loop below compares something
    for name, g in one.items():
        if name.startswith("grad."):
            torch.testing.assert_close(r0[name], g, rtol=1e-4, atol=1e-6)
            torch.testing.assert_close(acc[name], g, rtol=1e-4, atol=1e-6)
    for name in r0:
        assert torch.equal(r0[name], r1[name]), name  # both ranks hold the same model
    for other in (r0, acc):  # 3 steps later, the same codebook as one process with the whole batch
        for name in ("state.quantizer.codebook", "state.quantizer.ema_count", "state.quantizer.ema_sum"):
            torch.testing.assert_close(other[name], one[name], rtol=1e-4, atol=1e-5)


@pytest.mark.slow  # trains
def test_dead_code_resets_keep_the_ranks_identical(windows, tmp_path):
    r0, r1 = _steps(windows, tmp_path / "reset", 2, 4, threshold=1.0)
    assert not torch.equal(r0["state.quantizer.codebook"], _initial_codebook())  # codes moved / were reset
    for name in r0:
        assert torch.equal(r0[name], r1[name]), name


def _initial_codebook() -> torch.Tensor:
    from speech_gestures.models.config import RQVAEConfig
    from speech_gestures.models.rqvae import RQVAE
    torch.manual_seed(0)
    return RQVAE(RQVAEConfig(hidden=(16, 16, 16), attn_blocks=1, res_blocks=1, codebook_size=32)).quantizer.codebook


@pytest.mark.slow  # trains
def test_torchrun_trains_a_beat2_corpus_resumes_with_another_world_size_and_generates(tmp_path, shared_data):
    data, model = tmp_path / "beat2", tmp_path / "model"
    build_corpus(data, shared_data / "beat2", 4, split={3: "val"})
    cli = [sys.executable, "-m", "speech_gestures"]
    common = ["--data", str(data), "--quiet", "--batch-size", "8"]
    r = _run(TORCHRUN + ["-m", "speech_gestures", "train-vae", *common, "--epochs", "1", "--out", str(model), *TINY_VAE])
    assert r.stdout.count("RQ-VAE trained") == 1  # only rank 0 reports
    meta = json.loads((model / "rqvae.json").read_text())
    assert meta["world_size"] == 2
    assert json.loads((model / "rqvae.train.json").read_text())["info"]["world_size"] == 2
    # resume in one process with the same global batch
    _run(cli + ["train-vae", *common, "--epochs", "2", "--resume", "--out", str(model), *TINY_VAE])
    meta = json.loads((model / "rqvae.json").read_text())
    assert meta["world_size"] == 1 and meta["epoch"] == 2
    _run(TORCHRUN + ["-m", "speech_gestures", "train-prior", *common, "--epochs", "1", "--model", str(model), *TINY_PRIOR])
    prior = json.loads((model / "prior.json").read_text())
    assert prior["world_size"] == 2
    assert prior["config"]["speakers"] == ["2_scott", "4_lawrence", "6_carla"]  # from the BEAT2 names
    rows = (model / "prior_log.csv").read_text().splitlines()
    assert len(rows) == 2  # header + one epoch, written once
    out = tmp_path / "gen"
    _run(cli + ["generate", "--audio", str(data / "wave16k" / "2_scott_0_1_1.wav"),
                "--transcript", str(data / "textgrid" / "2_scott_0_1_1.TextGrid"),
                "--model", str(model), "--out", str(out), "--candidates", "1", "--speaker", "4_lawrence"])
    assert (out / "candidate_1.npz").is_file()
    assert json.loads((out / "tokens.json").read_text())["speaker"] == "4_lawrence"


def _children(pid: int) -> list[int]:
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    if int(f.read().rsplit(")", 1)[1].split()[1]) == pid:
                        out.append(int(d))
            except (OSError, ValueError, IndexError):
                pass
    return out


@pytest.mark.slow  # trains
def test_a_killed_worker_leaves_the_last_complete_checkpoint_to_resume_from(tmp_path, shared_data):
    import signal
    import time

    from speech_gestures.core.generation.model_folder import load_vae

    data, model = tmp_path / "beat2", tmp_path / "model"
    build_corpus(data, shared_data / "beat2", 3, split=None)
    base = ["-m", "speech_gestures", "train-vae", "--data", str(data), "--quiet", "--batch-size", "8",
            "--out", str(model), *TINY_VAE]
    proc = subprocess.Popen(TORCHRUN + base + ["--epochs", "200"], env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 300
        while not (model / "rqvae.json").is_file():  # the first epoch is saved: kill a worker in a later one
            assert proc.poll() is None and time.monotonic() < deadline, "torchrun ended before its first save"
            time.sleep(0.05)
        time.sleep(0.3)
        workers = _children(proc.pid)
        assert workers, "no torchrun workers found"
        os.kill(workers[-1], signal.SIGKILL)
        assert proc.wait(timeout=120) != 0  # torchrun reports the failed worker and stops the others
    finally:
        if proc.poll() is None:
            proc.kill()
    vae, _ = load_vae(model)  # the files on disk are one complete set
    done = json.loads((model / "rqvae.json").read_text())["epoch"]
    assert 1 <= done < 200
    _run([sys.executable, *base, "--epochs", str(done + 1), "--resume"])
    assert json.loads((model / "rqvae.json").read_text())["epoch"] == done + 1


@pytest.mark.slow  # trains
def test_an_error_on_a_rank_ends_the_torchrun_run_instead_of_hanging(tmp_path):
    r = subprocess.run(TORCHRUN + ["-m", "speech_gestures", "train-vae", "--data", str(tmp_path / "missing"),
                                   "--out", str(tmp_path / "m"), "--quiet"],
                       env=_env(), capture_output=True, text=True, timeout=180)
    assert r.returncode != 0
    assert "does not exist" in r.stderr
