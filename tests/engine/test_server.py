"""core/engine/server.py: the engine as a real child process: JSON lines, results through .npz, typed errors,
cancel, the requests it refuses before the work."""

import os
import time

import numpy as np
import pytest

from speech_gestures.core.speech.audio import file_hash
from speech_gestures.errors import AudioError, EngineError, InputError


def test_ping_reports_the_engine_python(client):
    r = client.request("ping", timeout=120)
    assert r["pid"] != os.getpid() and r["torch"]


def test_generate_slice_and_reroll(client, request_args):
    args = dict(request_args, start=2.0, end=12.0, num_frames=250)
    progress = []
    r = client.request("generate", on_progress=lambda f, m: progress.append(f), timeout=300, **args)
    data = np.load(r["npz"])
    assert data["quats"].shape == (2, 250, 21, 4) and r["num_frames"] == 250
    assert r["num_slots"] == 50 and data["tokens"].shape == (2, 50, r["depth"])
    assert progress and progress == sorted(progress) and progress[-1] == 1.0
    # Words come back in file time, limited to the slice.
    assert r["words"] and all(w[2] > 2.0 and w[1] < 12.0 for w in r["words"])

    # The result travels once: tokens only in the npz; the audio's hash comes back with it.
    assert "tokens" not in r and r["audio_hash"] == file_hash(args["audio"])
    assert r["first_frame"] == 0 and r["frames"] == 250
    tokens = data["tokens"][0]
    rr = client.request("reroll", timeout=300, **dict(args, tokens=tokens.tolist(), slots=[10, 11], seed=77,
                                                      top_k=0, temperature=2.0))
    rerolled = dict(np.load(rr["npz"]))  # read now: the next request writes the same file
    new = rerolled["tokens"][0]
    keep = np.ones(50, bool)
    keep[[10, 11]] = False
    np.testing.assert_array_equal(new[keep], tokens[keep])
    assert not np.array_equal(new[[10, 11]], tokens[[10, 11]])
    # A local reroll (protocol 2) returns only the frames asked for, and the same motion there.
    local = client.request("reroll", timeout=300, **dict(args, tokens=tokens.tolist(), slots=[10, 11], seed=77,
                                                         top_k=0, temperature=2.0, frames=[50, 80]))
    assert (local["first_frame"], local["frames"], local["num_frames"]) == (50, 30, 250)
    q_local, q_full = np.load(local["npz"])["quats"], rerolled["quats"]
    assert q_local.shape == (1, 30, 21, 4)
    assert np.abs(np.sum(q_local[0] * q_full[0, 50:80], axis=-1)).min() > 1 - 1e-5


def test_speech_gain_shapes_the_motion_not_the_tokens(client, request_args):
    """'speech_gain' in a request: 0 decodes the model's motion through pauses, 1 calms it; one seed
    samples the same tokens either way (the gain acts after sampling, beat search being off)."""
    got = {}
    for gain in (0.0, 1.0):
        r = client.request("generate", timeout=300, **dict(request_args, start=2.0, end=12.0, candidates=1,
                                                           seed=3, speech_gain=gain))
        got[gain] = dict(np.load(r["npz"]))
    np.testing.assert_array_equal(got[0.0]["tokens"], got[1.0]["tokens"])
    assert np.abs(got[0.0]["quats"] - got[1.0]["quats"]).max() > 1e-3


def test_user_errors_come_back_typed(client, request_args, tmp_path):
    with pytest.raises(AudioError, match="missing.wav"):
        client.request("generate", timeout=120, **dict(request_args, audio=str(tmp_path / "missing.wav")))
    with pytest.raises(InputError):
        client.request("generate", timeout=120, **dict(request_args, candidates=0))
    with pytest.raises(EngineError, match="Unknown engine command"):
        client.request("nope", timeout=60)
    # The engine keeps serving after errors.
    assert client.request("ping", timeout=60)["pid"]


def test_cancel_stops_a_running_request(client, request_args):
    rid = client.submit("generate", **dict(request_args, candidates=8))
    client.cancel(rid)
    deadline = time.monotonic() + 120
    events = []
    while time.monotonic() < deadline and not any(e["event"] in ("result", "error") for e in events):
        time.sleep(0.05)
        events += client.poll(rid)
    last = events[-1]
    # A cancel that arrives before the first progress check still cancels; one after the result is a no-op.
    assert last["event"] == "error" and last["error"]["type"] == "CancelledError"


def test_a_range_starting_before_the_file_is_padded_with_silence(client, request_args):
    # Blender's sound offset delays a sound: the strip's range then starts before the file.
    r = client.request("generate", timeout=300, **dict(request_args, start=-1.0, end=4.0, num_frames=125))
    assert r["num_frames"] == 125 and r["num_slots"] == 25
    assert all(w[1] >= 0.0 for w in r["words"])


def test_audio_too_long_or_unusable_is_refused_and_the_engine_keeps_serving(client, request_args, tmp_path):
    """Issue 19: the 200 kB wav at 1 Hz (27.8 h) took the engine down while it was decoded."""
    import soundfile as sf

    long = tmp_path / "one_hz.wav"
    sf.write(long, np.zeros(100_000, np.int16), 1, subtype="PCM_16")
    t = time.monotonic()
    with pytest.raises(AudioError, match="27:46:40 long"):
        client.request("generate", timeout=120, **dict(request_args, audio=str(long)))
    assert time.monotonic() - t < 30
    loud = tmp_path / "loud.wav"
    x = np.zeros(32000, np.float32)
    x[100] = 1e30
    sf.write(loud, x, 16000, subtype="FLOAT")
    with pytest.raises(AudioError, match="unusable samples"):
        client.request("generate", timeout=120, **dict(request_args, audio=str(loud), transcript=None))
    assert client.request("ping", timeout=60)["pid"]


def test_far_too_many_words_are_refused_before_the_work(client, request_args):
    """1.5 million words in a request took 132 s; refused when the request is read."""
    t = time.monotonic()
    with pytest.raises(InputError, match="1,500,000 words"):
        client.request("generate", timeout=120, **dict(request_args, words=[["w", 1.0, 1.1]] * 1_500_000))
    with pytest.raises(Exception, match="not this recording's transcript"):
        client.request("generate", timeout=120, **dict(request_args, transcript=None,
                                                       transcript_text="hello " * 400_000))
    assert time.monotonic() - t < 60
    assert client.request("ping", timeout=60)["pid"]


def test_a_huge_token_and_an_out_folder_are_input_errors_before_the_work(client, request_args, tmp_path):
    """Issue 19: a token of 2**70 was 'Internal engine error: OverflowError'; an existing folder as
    'out' was found after 7.6 s of work."""
    client.request("ping", timeout=120)  # started: what is timed below is the request alone
    t = time.monotonic()
    with pytest.raises(InputError, match="out"):
        client.request("generate", timeout=120, **dict(request_args, out=str(tmp_path)))
    assert time.monotonic() - t < 5
    first = client.request("generate", timeout=300, **dict(request_args, candidates=1))
    tokens = np.load(first["npz"])["tokens"][0].tolist()
    tokens[3][0] = 2**70
    with pytest.raises(InputError, match="tokens") as info:
        client.request("reroll", timeout=120, **dict(request_args, tokens=tokens, slots=[1]))
    assert "Internal" not in str(info.value)
    assert client.request("ping", timeout=60)["pid"]


# ---- issue 16: words where they are spoken, in the engine ----

@pytest.fixture()
def speech_slice(shared_data, tmp_path):
    """(wav path, its reference words): the first 7.3 s of a BEAT2 recording, cut in a pause."""
    import soundfile as sf

    from speech_gestures.core.speech.transcript import load_transcript

    data, sr = sf.read(shared_data / "beat2" / "2_scott_0_2_2.wav", dtype="float32")
    wav = tmp_path / "slice.wav"
    sf.write(wav, data[: int(7.3 * sr)], sr, subtype="PCM_16")
    return wav, [w for w in load_transcript(shared_data / "beat2" / "2_scott_0_2_2.TextGrid") if w.end <= 7.3]


def _messages(events: list) -> list[str]:
    return [m for _, m in events]


def test_transcribe_returns_the_words_and_keeps_them(client, speech_slice, tmp_path):
    from speech_gestures.core.evaluation.word_accuracy import word_error_rate

    wav, ref = speech_slice
    events: list = []
    r = client.request("transcribe", audio=str(wav), on_progress=lambda f, m: events.append((f, m)), timeout=120)
    assert r["word_source"] == "recognised" and r["audio_hash"] == file_hash(wav)
    assert word_error_rate([w[0] for w in r["words"]], [w.text for w in ref]) <= 0.6
    assert r["text"].split() == [w[0] for w in r["words"]] and r["duration"] == pytest.approx(7.3, abs=1e-3)
    assert "recognising the words" in _messages(events) and [f for f, _ in events] == sorted(f for f, _ in events)
    events.clear()
    again = client.request("transcribe", audio=str(wav), on_progress=lambda f, m: events.append((f, m)), timeout=60)
    assert again["words"] == r["words"] and "recognising the words" not in _messages(events)  # kept
    with pytest.raises(AudioError, match="missing.wav"):
        client.request("transcribe", audio=str(tmp_path / "missing.wav"), timeout=60)
    with pytest.raises(InputError, match="No audio file"):
        client.request("transcribe", timeout=60)


def test_words_are_aligned_once_per_recording_and_text(client, request_args, speech_slice):
    """Generate after Transcribe aligns nothing (the text is the recognised words), an edited text
    is aligned once (a second Generate and a reroll align nothing), and no transcript at all is the
    recognised words; the result says where the times came from, and the progress rises to 1."""
    wav, ref = speech_slice
    base = dict(request_args, audio=str(wav), transcript=None, candidates=1)

    def generate(cmd: str = "generate", **extra) -> tuple[dict, list[str]]:
        events: list = []
        result = client.request(cmd, on_progress=lambda f, m: events.append((f, m)), timeout=300, **dict(base, **extra))
        fractions = [f for f, _ in events]
        assert fractions == sorted(fractions) and fractions[-1] == 1.0, events
        return result, _messages(events)

    heard = client.request("transcribe", audio=str(wav), timeout=120)
    r, said = generate(transcript_text=heard["text"])
    assert r["word_source"] == "recognised" and "aligning the transcript to the audio" not in said
    assert [w[0] for w in r["words"]] == [w[0] for w in heard["words"]]
    edited = " ".join(w.text for w in ref)  # the artist corrected the recognised text
    r, said = generate(transcript_text=edited)
    assert r["word_source"] == "aligned" and "aligning the transcript to the audio" in said
    assert [w[0] for w in r["words"]] == [w.text for w in ref]
    again, said = generate(transcript_text=edited.replace(" ", "\n"), seed=9)  # re-wrapped: the same words
    assert again["words"] == r["words"] and "aligning the transcript to the audio" not in said
    tokens = np.load(again["npz"])["tokens"][0].tolist()
    rr, said = generate("reroll", transcript_text=edited, tokens=tokens, slots=[3])
    assert rr["words"] == r["words"] and not any(m.startswith(("aligning", "recognising")) for m in said)
    r, said = generate()  # no transcript: the words recognised (kept from the transcription)
    assert r["word_source"] == "recognised" and "recognising the words" not in said
    assert generate(words=[])[0]["word_source"] == "none"


def test_a_cancel_stops_recognition_between_chunks(client, shared_data):
    """Recognising a minute takes seconds: a cancel is seen at the next chunk, not at the end."""
    rid = client.submit("transcribe", audio=str(shared_data / "beat2" / "2_scott_0_3_3.wav"))  # 68 s
    events: list = []
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not any(e.get("message") == "recognising the words" for e in events):
        time.sleep(0.02)
        events += client.poll(rid)
    t = time.monotonic()
    client.cancel(rid)
    while time.monotonic() < deadline and not any(e["event"] in ("result", "error") for e in events):
        time.sleep(0.02)
        events += client.poll(rid)
    assert events[-1]["event"] == "error" and events[-1]["error"]["type"] == "CancelledError", events[-1]
    assert time.monotonic() - t < 5.0  # one chunk of at most 15 s decodes in about 2 s
    assert client.request("ping", timeout=60)["pid"]
