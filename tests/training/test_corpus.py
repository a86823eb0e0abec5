"""The streaming corpus (core/training/corpus.py) on BEAT2-layout folders built from the real clip: the cache
and its manifest, re-processing only what changed, the split file, speakers, and windows read from
the memory maps equal to the in-memory windows of core/training/dataset.py."""

import json
import os

import numpy as np
import pytest
import soundfile as sf

from speech_gestures.core.training import corpus as corpus_mod
from speech_gestures.core.training.corpus import WindowSource, open_corpus, speaker_of
from speech_gestures.core.motion.normalizer import Normalizer
from speech_gestures.core.training.dataset import load_split, make_windows
from speech_gestures.core.speech.vocab import build_vocabulary
from synthetic_beat2 import build_corpus


@pytest.fixture()
def beat2_corpus(tmp_path, shared_data):
    """Six 16 s takes of three speakers; take 4 val, 5 test, 6 additional (= train)."""
    root = tmp_path / "beat2"
    build_corpus(root, shared_data / "beat2", 6, split={3: "val", 4: "test", 5: "additional"})
    return root


def test_speaker_from_the_beat2_file_name():
    assert speaker_of("2_scott_0_1_1") == "2_scott"
    assert speaker_of("12_kieks_1_3_3") == "12_kieks"
    assert speaker_of("take1") == "default"


def test_cache_manifest_split_file_and_speakers(beat2_corpus, tmp_path):
    cache = tmp_path / "cache"
    c = open_corpus(beat2_corpus, cache, progress=False)
    assert sorted(c.processed) == sorted(t.name for t in c.takes) and len(c.takes) == 6
    assert c.speakers == ["2_scott", "4_lawrence", "6_carla"]
    split = {t.name: t.split for t in c.takes}
    assert split["2_scott_0_4_4"] == "val" and split["4_lawrence_0_5_5"] == "test"
    assert split["6_carla_0_6_6"] == "train"  # "additional" trains, as in EMAGE
    manifest = json.loads((cache / "manifest.json").read_text())
    assert manifest["feature_version"] == corpus_mod.FEATURE_VERSION
    entry = manifest["takes"]["2_scott_0_1_1"]
    assert entry["speaker"] == "2_scott" and entry["frames"] == 320 and entry["samples"] == 16 * 16000
    assert set(entry["sources"]) == {"motion", "audio", "transcript"}
    assert all(len(s["sha256"]) == 64 for s in entry["sources"].values())
    feats = np.load(cache / "takes" / "2_scott_0_1_1" / "features.npy", mmap_mode="r")
    assert feats.shape == (320, 126) and feats.dtype == np.float32
    # windows: train takes only (4 of them, plain + mirrored), val take whole, no test take
    rows = c.windows("train", 64, 10, 0.85, mirror=True)
    assert len(rows) == 4 * 2 * len(range(0, 320 - 64 + 1, 10))
    assert {c.takes[i].split for i in rows[:, 0]} == {"train"}
    val = c.windows("val", 64, 10, 0.85, mirror=True)
    assert {c.takes[i].name for i in val[:, 0]} == {"2_scott_0_4_4"} and not val[:, 2].any()


def test_default_cache_beside_the_data(beat2_corpus):
    c = open_corpus(beat2_corpus, progress=False)
    assert c.root == beat2_corpus.resolve() / ".speech-gestures-cache"


def test_only_a_changed_or_added_take_is_processed_again(beat2_corpus, tmp_path, shared_data):
    cache = tmp_path / "cache"
    open_corpus(beat2_corpus, cache, progress=False)
    assert open_corpus(beat2_corpus, cache, progress=False).processed == []
    # touched but the same bytes: hashed again, not processed again
    wav = beat2_corpus / "wave16k" / "4_lawrence_0_2_2.wav"
    os.utime(wav, ns=(1, 1))
    assert open_corpus(beat2_corpus, cache, progress=False).processed == []
    # other bytes: only that take
    audio, sr = sf.read(str(wav), dtype="int16")
    sf.write(str(wav), (audio // 2).astype(np.int16), sr, subtype="PCM_16")
    c = open_corpus(beat2_corpus, cache, progress=False)
    assert c.processed == ["4_lawrence_0_2_2"]
    # an added take: only that one; a removed one leaves the manifest
    extra = tmp_path / "extra"
    build_corpus(extra, shared_data / "beat2", 7, split=None)
    for sub, ext in (("smplxflame_30", ".npz"), ("wave16k", ".wav"), ("textgrid", ".TextGrid")):
        (beat2_corpus / sub / f"2_scott_0_7_7{ext}").write_bytes((extra / sub / f"2_scott_0_7_7{ext}").read_bytes())
        (beat2_corpus / sub / f"6_carla_0_6_6{ext}").unlink()
    c = open_corpus(beat2_corpus, cache, progress=False)
    assert c.processed == ["2_scott_0_7_7"]
    assert "6_carla_0_6_6" not in json.loads((cache / "manifest.json").read_text())["takes"]
    assert not (cache / "takes" / "6_carla_0_6_6").exists()
    # the take is not in the split file: left out of training
    assert {t.name: t.split for t in c.takes}["2_scott_0_7_7"] == "none"


def test_a_new_feature_version_processes_everything(beat2_corpus, tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    open_corpus(beat2_corpus, cache, progress=False)
    monkeypatch.setattr(corpus_mod, "FEATURE_VERSION", corpus_mod.FEATURE_VERSION + 1)
    assert len(open_corpus(beat2_corpus, cache, progress=False).processed) == 6


def test_windows_from_the_maps_equal_the_in_memory_windows(shared_data, tmp_path):
    """Time split (no split file): statistics, features, audio and word ids as core/training/dataset.py."""
    c = open_corpus(shared_data / "beat2", tmp_path / "cache", progress=False)
    assert [t.split for t in c.takes] == ["time"]
    train_clips, val_clips = load_split(shared_data / "beat2", 0.85, mirror=True)
    ref = Normalizer.fit(train_clips)
    norm = c.normalizer(0.85, mirror=True)
    np.testing.assert_allclose(norm.mean, ref.mean, atol=1e-6)
    np.testing.assert_allclose(norm.std, ref.std, rtol=1e-5)

    sentences = [[w.text for w in clip.words] for clip in train_clips]
    assert c.sentences(0.85, mirror=True) == sentences
    vocab = build_vocabulary(sentences)
    src = WindowSource(c, ref, 64, audio=True, vocab=vocab)
    for part, clips in (("train", train_clips), ("val", val_clips)):
        rows = c.windows(part, 64, 10, 0.85, mirror=True)
        want = make_windows(clips, ref, 64, 10)
        got = src.batch(rows)
        assert got["features"].shape == want.features.shape
        np.testing.assert_allclose(got["features"], want.features, atol=1e-6)
        np.testing.assert_array_equal(got["ids"], np.stack([vocab.encode(f) for f in want.frame_words]))
        np.testing.assert_allclose(got["wav"], want.wav, atol=1e-7)


def test_at_most_a_few_takes_are_mapped_at_once(beat2_corpus, tmp_path, monkeypatch):
    monkeypatch.setattr(corpus_mod, "MAX_OPEN_TAKES", 2)
    c = open_corpus(beat2_corpus, tmp_path / "cache", progress=False)
    rows = c.windows("train", 64, 10, 0.85, mirror=False)
    src = WindowSource(c, c.normalizer(0.85, False), 64, audio=True)
    src.batch(rows)
    assert len(src._open) == 2


def test_each_window_carries_its_takes_speaker(beat2_corpus, tmp_path):
    c = open_corpus(beat2_corpus, tmp_path / "cache", progress=False)
    speakers = tuple(c.speakers)
    rows = c.windows("train", 64, 10, 0.85, mirror=True)
    got = WindowSource(c, c.normalizer(0.85, True), 64, speakers=speakers).batch(rows)["speaker"]
    want = [speakers.index(c.takes[i].speaker) for i in rows[:, 0]]
    assert got.tolist() == want and set(want) == {0, 1, 2}


def test_a_window_read_at_a_tempo_stretches_motion_audio_and_words_together(shared_data, tmp_path):
    """Tempo augmentation (PriorConfig.tempo_augment): at tempo 1 the window is the recorded one; at
    1.25 its 64 frames are 80 recorded frames ending where the recorded window ends, the audio is
    those 80 frames' samples squeezed into 64 frames' length, and each frame keeps its word."""
    c = open_corpus(shared_data / "beat2", tmp_path / "cache", progress=False)
    vocab = build_vocabulary(c.sentences(0.85, mirror=False))
    norm = c.normalizer(0.85, mirror=False)
    src = WindowSource(c, norm, 64, audio=True, vocab=vocab)
    rows = c.windows("train", 64, 10, 0.85, mirror=False)[20:23]
    plain = src.batch(rows)
    same = src.batch(rows, np.ones(len(rows)))
    for key in ("features", "wav", "ids"):
        np.testing.assert_array_equal(same[key], plain[key])

    fast = src.batch(rows, np.full(len(rows), 1.25))
    i, a, _ = rows[0].tolist()
    earlier = src.batch(np.array([[i, a - 16, 0]]))    # recorded frames a - 16 .. a + 47
    assert fast["features"].shape == plain["features"].shape and fast["wav"].shape == plain["wav"].shape
    # Fast frame f is recorded frame a - 16 + 1.25 f: every fourth lands on a whole frame.
    np.testing.assert_allclose(fast["features"][0, 0:49:4], earlier["features"][0, 0:61:5], atol=1e-5)
    np.testing.assert_allclose(fast["features"][0, 63], plain["features"][0, 63], atol=0.5)  # ends near its end
    assert not np.allclose(fast["features"], plain["features"])
    np.testing.assert_array_equal(fast["ids"][0, 0:49:4], earlier["ids"][0, 0:61:5])
    # Audio: the 80 recorded frames' loudness, in the same order, squeezed into 64 frames.
    per = plain["wav"].shape[1] // 64
    recorded = np.concatenate([earlier["wav"][0], plain["wav"][0][-16 * per:]])
    env_rec = np.interp(np.arange(64) * 1.25, np.arange(80), np.abs(recorded).reshape(80, per).mean(1))
    env_fast = np.abs(fast["wav"][0]).reshape(64, per).mean(1)
    assert np.corrcoef(env_fast, env_rec)[0, 1] > 0.8
