"""Long clips (issue 10, items 2 and 9): memory flat in clip length apart from the audio and the
output, sizes refused by the engine before any work, and a cancel (or a parent that has gone)
stopping work at once. (The size check itself: test_take_size.py; chunked decoding equal to one
decode of the whole clip: test_decoding.py.)

The long speech is a real BEAT2 recording repeated (tests/support/common.py ``long_speech``); memory is the
peak resident size of a child process (``os.wait4``), never a time.
"""

from __future__ import annotations

import json
import os
import queue
import subprocess
import sys
import threading
import time

import pytest

import common
from speech_gestures.core.speech.audio import SAMPLE_RATE, load_audio
from speech_gestures.core.engine.client import EngineClient
from speech_gestures.core.generation.generator import Generator
from speech_gestures.core.speech.transcript import load_transcript
from speech_gestures.errors import CancelledError, InputError
from speech_gestures.sampling_settings import SamplingSettings as S


@pytest.fixture(scope="module")
def speech_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("long_speech")


@pytest.fixture(scope="module")
def gen(tiny_model):
    return Generator(tiny_model)


def peak_rss_mb(cmd: list[str]) -> float:
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            env=dict(os.environ, OMP_NUM_THREADS="1"))
    err = proc.stderr.read()
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    assert proc.returncode == 0, err.decode()[-2000:]
    return usage.ru_maxrss / 1024


@pytest.mark.slow
def test_memory_grows_only_by_the_audio_and_the_output(tiny_model, speech_dir, tmp_path):
    peaks = {}
    for minutes in (1, 20):
        wav, tg = common.long_speech(speech_dir, minutes)
        peaks[minutes] = peak_rss_mb([sys.executable, "-m", "speech_gestures", "generate", "--audio", str(wav),
                                      "--transcript", str(tg), "--model", str(tiny_model), "--candidates", "5",
                                      "--quiet", "--out", str(tmp_path / f"o{minutes}")])
    # What must grow with the clip: the audio (float32 at 16 kHz) and the output quaternions
    # (5 takes x 30 fps x 21 joints x 4 float32). Before chunking, 20 minutes grew by ~1.3 GB.
    extra_s = 19 * 60
    inherent_mb = (extra_s * SAMPLE_RATE * 4 + 5 * extra_s * 30 * 21 * 4 * 4) / 2**20
    growth = peaks[20] - peaks[1]
    assert growth < 1.3 * inherent_mb, (peaks, inherent_mb)


def test_the_engine_refuses_sizes_before_the_work(tiny_model, shared_data, tmp_path):
    client = EngineClient(env={"OMP_NUM_THREADS": "1"})
    try:
        base = dict(model=str(tiny_model), audio=str(shared_data / "speech" / "61-70968-0000.flac"),
                    out=str(tmp_path / "r.npz"), fps=30)
        with pytest.raises(InputError, match="num_frames"):
            client.request("generate", timeout=120, **base, num_frames=10**9)
        with pytest.raises(InputError, match="audio range"):
            client.request("generate", timeout=120, **base, end=1e7)
        assert client.request("ping", timeout=60)["pid"] and not (tmp_path / "r.npz").exists()
    finally:
        client.stop()


def test_a_cancel_stops_inside_the_first_chunk(gen, speech_dir):
    wav_path, tg = common.long_speech(speech_dir, 10)
    wav, words = load_audio(wav_path), load_transcript(tg)
    flag = threading.Event()
    messages: list[str] = []
    steps_after = []

    def progress(frac: float, msg: str) -> None:
        messages.append(msg)
        if "sampling" in msg:
            flag.set()  # as the engine's stdin thread does when a cancel arrives

    def count(_module, _inputs) -> None:
        if flag.is_set():
            steps_after.append(1)

    handle = gen.prior.register_forward_pre_hook(count)  # the prior's own steps, counted
    try:
        with pytest.raises(CancelledError):
            gen.generate(wav, words, S(candidates=5), fps=30.0, progress=progress, cancelled=flag.is_set)
    finally:
        handle.remove()
    # The first network step after the cancel stopped the work: no later chunk began.
    assert not any("part 2/" in m for m in messages) and "decoding motion" not in messages, messages
    assert len(steps_after) <= 1, len(steps_after)


class _Engine:
    def __init__(self) -> None:
        self.proc = subprocess.Popen([sys.executable, "-m", "speech_gestures", "engine"], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                                     env=dict(os.environ, OMP_NUM_THREADS="1"))
        self.events: "queue.Queue[dict]" = queue.Queue()
        threading.Thread(target=lambda: [self.events.put(json.loads(x)) for x in self.proc.stdout],
                         daemon=True).start()

    def send(self, **req) -> None:
        self.proc.stdin.write(json.dumps(req) + "\n")
        self.proc.stdin.flush()

    def wait_for(self, pred, timeout: float = 120.0) -> dict:
        deadline = time.monotonic() + timeout
        while True:
            ev = self.events.get(timeout=max(0.1, deadline - time.monotonic()))
            if pred(ev):
                return ev


def test_a_closed_stdin_stops_a_running_request(tiny_model, speech_dir, tmp_path):
    wav, tg = common.long_speech(speech_dir, 20)
    out = tmp_path / "r.npz"
    engine = _Engine()
    try:
        engine.send(id=1, cmd="generate", model=str(tiny_model), audio=str(wav), transcript=str(tg), candidates=5,
                    out=str(out))
        engine.wait_for(lambda e: e.get("event") == "progress" and "sampling" in e.get("message", ""))
        engine.proc.stdin.close()  # the parent has gone
        engine.proc.wait(timeout=120)
        # The work stopped: the 20-minute generation was never finished and written.
        assert not out.exists()
    finally:
        engine.proc.kill()
        engine.proc.wait()


def test_a_cancel_frees_the_engine_for_the_next_request(tiny_model, speech_dir, tmp_path):
    wav, tg = common.long_speech(speech_dir, 20)
    client = EngineClient(env={"OMP_NUM_THREADS": "1"})
    try:
        rid = client.submit("generate", model=str(tiny_model), audio=str(wav), transcript=str(tg), candidates=5,
                            out=str(tmp_path / "r.npz"))
        events = []
        while not any("sampling" in e.get("message", "") for e in events):
            time.sleep(0.02)
            events += client.poll(rid)
            assert not any(e["event"] in ("result", "error") for e in events), events
        client.cancel(rid)
        while not any(e["event"] in ("result", "error") for e in events):
            time.sleep(0.02)
            events += client.poll(rid)
        assert events[-1]["event"] == "error" and events[-1]["error"]["type"] == "CancelledError"
        assert client.request("ping", timeout=60)["pid"]
        assert not (tmp_path / "r.npz").exists()
    finally:
        client.stop()
