"""The engine's caches (core/engine/cache.py, issue 19): keyed by what a model folder holds now,
bounded by count and bytes, least recently used out first."""

from __future__ import annotations

import os
import shutil

import numpy as np

from speech_gestures.core.engine.cache import LRUCache, audio_cache_key, model_cache_key


def test_a_model_retrained_in_place_gets_a_new_key(tiny_model, tmp_path):
    folder = tmp_path / "model"
    shutil.copytree(tiny_model, folder)
    before = model_cache_key(str(folder), "cpu")
    assert model_cache_key(str(folder), "cpu") == before  # nothing changed: the loaded model is reused
    # What a save does (models/checkpoint.py): a new file written beside, then renamed in.
    new = folder / "prior.safetensors.tmp"
    shutil.copyfile(folder / "prior.safetensors", new)
    os.replace(new, folder / "prior.safetensors")
    after = model_cache_key(str(folder), "cpu")
    assert after != before and after[:2] == before[:2]
    (folder / "hands.json").write_text("{}")  # a finger model added later is another model too
    assert model_cache_key(str(folder), "cpu") != after
    assert model_cache_key(str(folder), "gpu") != model_cache_key(str(folder), "cpu")
    assert model_cache_key("", "cpu") == ("", "cpu")


def test_models_are_bounded_by_count_least_recently_used_first(tiny_model, tmp_path):
    cache = LRUCache(max_items=2)
    keys = []
    for i in range(3):
        folder = tmp_path / f"m{i}"
        shutil.copytree(tiny_model, folder)
        keys.append(model_cache_key(str(folder), "cpu"))
    cache.put(keys[0], "model 0")
    cache.put(keys[1], "model 1")
    assert cache.get(keys[0]) == "model 0"  # used: now the most recent
    cache.put(keys[2], "model 2")
    assert keys[1] not in cache and cache.get(keys[0]) == "model 0" and len(cache) == 2


def test_a_retrained_models_old_version_is_dropped_at_once(tiny_model, tmp_path):
    folder = tmp_path / "model"
    shutil.copytree(tiny_model, folder)
    cache = LRUCache(max_items=4)
    old = model_cache_key(str(folder), "cpu")
    cache.put(old, "old weights")
    (folder / "hands.json").write_text("{}")
    new = model_cache_key(str(folder), "cpu")
    cache.drop_other_versions(new)
    cache.put(new, "new weights")
    assert old not in cache and cache.get(new) == "new weights"


def test_audio_is_bounded_by_bytes(tmp_path):
    cache = LRUCache(max_bytes=3 * 2**20)
    waves = {}
    for i in range(4):
        path = tmp_path / f"{i}.wav"
        path.write_bytes(b"x" * (i + 1))
        waves[i] = (np.zeros(2**18, np.float32), f"hash{i}")  # 1 MB each
        cache.put(audio_cache_key(str(path)), waves[i], waves[i][0].nbytes)
    assert cache.nbytes == 3 * 2**20 and len(cache) == 3
    assert audio_cache_key(str(tmp_path / "0.wav")) not in cache
    huge = np.zeros(2**20, np.float32)  # 4 MB: more than the whole cache, used once and not kept
    assert cache.put(("big",), (huge, "h"), huge.nbytes)[0] is huge and ("big",) not in cache
    assert cache.nbytes == 3 * 2**20
    (tmp_path / "1.wav").write_bytes(b"changed")  # a replaced recording: another key
    assert audio_cache_key(str(tmp_path / "1.wav")) not in cache
    assert audio_cache_key(str(tmp_path / "missing.wav")) is None
