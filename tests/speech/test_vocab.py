"""core/speech/vocab.py: ids, encode/decode, JSON round trip, FastText vectors on BEAT2 transcripts."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from speech_gestures.errors import InputError
from speech_gestures.core.speech.transcript import load_transcript
from speech_gestures.core.speech.words import words_to_frames
from speech_gestures.core.speech.vocab import PAD, UNK, Vocabulary, build_vocabulary, word_vectors


@pytest.fixture(scope="module")
def beat2_sentences(shared_data: Path) -> list[list[str]]:
    """One word list per BEAT2 transcript (about 200 words each)."""
    return [[w.text for w in load_transcript(p)] for p in sorted((shared_data / "beat2").glob("*.TextGrid"))]


def test_build_order_and_ids() -> None:
    vocab = build_vocabulary([["b", "a", "The", "the"], ["a", "the", "c!", "..."]], min_count=1)
    assert vocab.words == [PAD, UNK, "the", "a", "b", "c"]  # by count, then alphabetically
    assert vocab.index(None) == 0 and vocab.index("zebra") == 1
    assert vocab.index("The,") == 2  # raw words are normalized
    assert build_vocabulary([["b", "a", "a"]], min_count=2).words == [PAD, UNK, "a"]
    assert Vocabulary(["x", "y"]).words == Vocabulary([PAD, UNK, "x", "y", "x"]).words


def test_encode_decode_and_json(shared_data: Path, beat2_sentences) -> None:
    vocab = build_vocabulary(beat2_sentences)
    assert len(vocab) > 300 and vocab.words[:2] == [PAD, UNK]
    words = load_transcript(shared_data / "beat2" / "2_scott_0_1_1.TextGrid")
    frames = words_to_frames(words, 200, fps=20.0)  # first 10 s
    ids = vocab.encode(frames + ["xylophonist"])
    assert ids.dtype == np.int64 and ids.shape == (201,)
    assert ids[0] == 0 and ids[-1] == 1  # silence -> PAD, unknown -> UNK
    assert vocab.decode(ids[:-1]) == frames
    assert vocab.decode([1]) == [UNK]
    with pytest.raises(InputError):
        vocab.decode([len(vocab)])
    again = Vocabulary.from_json(json.loads(json.dumps(vocab.to_json())))
    assert again == vocab and np.array_equal(again.encode(frames), ids[:-1])
    with pytest.raises(InputError):
        Vocabulary.from_json({"nope": 1})


def test_word_vectors_trained_deterministic(beat2_sentences) -> None:
    vocab = build_vocabulary(beat2_sentences)
    a = word_vectors(vocab, sentences=beat2_sentences, dim=300, seed=3, epochs=5)
    b = word_vectors(vocab, sentences=beat2_sentences, dim=300, seed=3, epochs=5)
    c = word_vectors(vocab, sentences=beat2_sentences, dim=300, seed=4, epochs=5)
    assert a.shape == (len(vocab), 300) and a.dtype == np.float32
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)
    assert np.all(a[0] == 0)
    np.testing.assert_allclose(a[1], a[2:].mean(axis=0), rtol=1e-5, atol=1e-6)
    assert np.all(np.linalg.norm(a[2:], axis=1) > 0)


@pytest.mark.slow
def test_word_vectors_independent_of_hash_seed(tmp_path: Path, shared_data: Path) -> None:
    """gensim is given a stable hash: two processes with different PYTHONHASHSEED agree."""
    code = (
        "import sys, numpy as np\n"
        "from speech_gestures.core.speech.transcript import load_transcript\n"
        "from speech_gestures.core.speech.vocab import build_vocabulary, word_vectors\n"
        f"s = [[w.text for w in load_transcript(r'{shared_data / 'beat2' / '2_scott_0_1_1.TextGrid'}')]]\n"
        "v = build_vocabulary(s)\n"
        "np.save(sys.argv[1], word_vectors(v, sentences=s, dim=300, seed=0, epochs=2))\n"
    )
    outs = []
    for hs in ("1", "12345"):
        out = tmp_path / f"v{hs}.npy"
        env = {**__import__("os").environ, "PYTHONHASHSEED": hs}
        subprocess.run([sys.executable, "-c", code, str(out)], check=True, env=env)
        outs.append(np.load(out))
    assert np.array_equal(outs[0], outs[1])


def test_word_vectors_from_vec_file(tmp_path: Path) -> None:
    vec = tmp_path / "tiny.vec"
    vec.write_text("2 4\nhello 1 0 0 0\nworld 0 1 0 0\n")
    vocab = Vocabulary(["hello", "world", "missing"])
    m = word_vectors(vocab, fasttext_path=vec, dim=4)
    assert m.shape == (5, 4)
    np.testing.assert_array_equal(m[2], [1, 0, 0, 0])
    np.testing.assert_array_equal(m[1], [0.5, 0.5, 0, 0])  # UNK = mean of the found words
    np.testing.assert_array_equal(m[4], m[1])  # a missing word starts as UNK
    with pytest.raises(InputError, match="4-d vectors"):
        word_vectors(vocab, fasttext_path=vec, dim=300)


def test_word_vectors_errors(tmp_path: Path) -> None:
    vocab = Vocabulary(["a"])
    with pytest.raises(InputError, match="either"):
        word_vectors(vocab)
    with pytest.raises(InputError, match="not found"):
        word_vectors(vocab, fasttext_path=tmp_path / "none.bin")
    with pytest.raises(InputError, match="No words"):
        word_vectors(vocab, sentences=[["..."]])
