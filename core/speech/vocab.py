"""Word vocabulary and its 300-d FastText vectors for the text encoder.

Index 0 is the padding token (frames in silence), index 1 the unknown word; the rest are the
training words, most frequent first. gensim is imported only inside :func:`word_vectors`.
"""

from __future__ import annotations

import logging
import zlib
from collections import Counter
from pathlib import Path
from typing import Iterable

import numpy as np

from ...errors import InputError
from .words import normalize_word

log = logging.getLogger(__name__)

PAD = "<pad>"
UNK = "<unk>"
PAD_INDEX = 0
UNK_INDEX = 1


class Vocabulary:
    """Maps normalized words to integer ids; ``words[i]`` is the word of id ``i``.

    ``Vocabulary(["hello", "world"])`` gets PAD and UNK put in front (ids 0 and 1); a list that
    already starts with them is taken as it is. Duplicates keep their first position.
    """

    def __init__(self, words: Iterable[str]) -> None:
        words = [w for w in words if w not in (PAD, UNK)]
        self.words: list[str] = [PAD, UNK]
        self._index: dict[str, int] = {PAD: PAD_INDEX, UNK: UNK_INDEX}
        for w in words:
            if w not in self._index:
                self._index[w] = len(self.words)
                self.words.append(w)

    def __len__(self) -> int:
        return len(self.words)

    def __contains__(self, word: str) -> bool:
        return word in self._index or normalize_word(word) in self._index

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Vocabulary) and self.words == other.words

    def __repr__(self) -> str:
        return f"Vocabulary({len(self)} words)"

    def index(self, word: str | None) -> int:
        """Id of ``word``: PAD for None or '', UNK when unknown. Raw words are normalized first."""
        if word is None:
            return PAD_INDEX
        i = self._index.get(word)
        if i is not None:
            return i
        norm = normalize_word(word)
        if not norm:
            return PAD_INDEX  # pure punctuation carries no word
        return self._index.get(norm, UNK_INDEX)

    def encode(self, frames: Iterable[str | None]) -> np.ndarray:
        """Ids of per-frame words (as :func:`~.words.words_to_frames` gives them).

        Returns:
            (F,) int64.
        """
        return np.array([self.index(w) for w in frames], dtype=np.int64)

    def decode(self, ids: Iterable[int]) -> list[str | None]:
        """Inverse of :meth:`encode`: PAD ids become None, unknown ids stay ``<unk>``."""
        out: list[str | None] = []
        for i in ids:
            i = int(i)
            if not 0 <= i < len(self.words):
                raise InputError(f"Word id {i} is outside the vocabulary of {len(self)} words.",
                                 "Use the vocabulary saved with the model that produced the ids.")
            out.append(None if i == PAD_INDEX else self.words[i])
        return out

    def to_json(self) -> dict:
        """JSON-able form stored next to a checkpoint."""
        return {"pad": PAD, "unk": UNK, "words": list(self.words)}

    @classmethod
    def from_json(cls, d: dict) -> "Vocabulary":
        """Inverse of :meth:`to_json`."""
        if not isinstance(d, dict) or not isinstance(d.get("words"), list):
            raise InputError("The vocabulary data has no 'words' list.",
                             "Use the vocab.json saved with the model, or retrain the model.")
        return cls(d["words"])


def build_vocabulary(sentences: Iterable[Iterable[str]], min_count: int = 1) -> Vocabulary:
    """Vocabulary of the normalized words seen at least ``min_count`` times.

    Words are ordered by frequency (most frequent first), ties alphabetically, so the same corpus
    always gives the same ids.
    """
    counts: Counter[str] = Counter()
    for sentence in sentences:
        counts.update(n for n in (normalize_word(w) for w in sentence) if n)
    kept = [w for w, c in counts.items() if c >= min_count]
    kept.sort(key=lambda w: (-counts[w], w))
    return Vocabulary(kept)


def _stable_hash(s: str) -> int:
    """Process-independent string hash for gensim (Python's ``hash`` varies with PYTHONHASHSEED)."""
    return zlib.crc32(s.encode("utf-8"))


_FASTTEXT_MAGIC = 793712314  # first int32 of a Facebook FastText .bin (format of 2017 onwards)
_FASTTEXT_HINT = ("Use an unmodified FastText file from fasttext.cc (the download may be incomplete: fetch it "
                  "again), or leave --fasttext out to train vectors on the transcripts.")


def _check_fasttext_header(path: Path) -> None:
    """Refuse files that cannot be FastText vectors before gensim reads them: its readers trust the
    header, so random bytes or a wrong count make it allocate gigabytes or raise odd errors."""
    size = path.stat().st_size
    with path.open("rb") as f:
        head = f.read(4096)
    if path.suffix.lower() == ".bin":
        if len(head) < 8 or int.from_bytes(head[:4], "little", signed=True) != _FASTTEXT_MAGIC:
            raise InputError(f"{path.name} is not a FastText .bin model (its header is wrong).", _FASTTEXT_HINT)
        return
    first = head.split(b"\n", 1)[0].split()
    if len(first) != 2 or not all(x.isdigit() for x in first):
        raise InputError(f"{path.name} is not a word2vec/FastText .vec file: its first line must be "
                         "'<words> <dimensions>'.", _FASTTEXT_HINT)
    words, dim = int(first[0]), int(first[1])
    # Every vector needs at least "w" + dim times " 0": 2 bytes per value.
    if words < 1 or dim < 1 or words * (2 * dim + 2) > size:
        raise InputError(f"{path.name} announces {words} vectors of {dim} values but holds only {size} bytes: "
                         "it is truncated or damaged.", _FASTTEXT_HINT)


def _load_fasttext(path: Path):
    """gensim KeyedVectors of a .bin (Facebook) or .vec/.txt (word2vec text) file; InputError naming
    the file when it is damaged."""
    from gensim.models import KeyedVectors
    from gensim.models.fasttext import load_facebook_vectors

    _check_fasttext_header(path)
    log.info("Loading FastText vectors from %s", path)
    try:
        if path.suffix.lower() == ".bin":
            return load_facebook_vectors(str(path))
        return KeyedVectors.load_word2vec_format(str(path), binary=False)
    except Exception as e:  # gensim raises what its parser hits: ValueError, AssertionError, EOFError ...
        raise InputError(f"{path.name} could not be read as FastText vectors "
                         f"({type(e).__name__}: {str(e)[:120]}).", _FASTTEXT_HINT) from None


def word_vectors(vocab: Vocabulary, fasttext_path: str | Path | None = None,
                 sentences: Iterable[Iterable[str]] | None = None, dim: int = 300, seed: int = 0,
                 epochs: int = 20) -> np.ndarray:
    """Embedding matrix for ``vocab``: pretrained FastText vectors, or FastText trained here.

    With ``fasttext_path`` ending in ``.bin`` (Facebook's binary model; out-of-vocabulary words get
    vectors from their character n-grams) or ``.vec``/``.txt`` (word2vec text format; words missing
    there get the UNK vector). Otherwise a small FastText model is trained on ``sentences`` with
    one worker, which makes it deterministic for a fixed ``seed`` (gensim's string hashing is
    given a stable hash, so PYTHONHASHSEED does not matter either).

    Row 0 (PAD) is zeros; row 1 (UNK) is the mean of the word rows.

    Returns:
        (V, dim) float32, V = len(vocab).

    Raises:
        InputError: neither a vectors file nor sentences were given, the file is missing, or its
            vectors do not have ``dim`` dimensions.
    """
    word_rows = vocab.words[2:]
    out = np.zeros((len(vocab), dim), dtype=np.float32)
    found = np.ones(len(word_rows), dtype=bool)

    if fasttext_path is not None:
        path = Path(fasttext_path)
        if not path.is_file():
            raise InputError(f"FastText vectors file not found: {path}",
                             "Download e.g. crawl-300d-2M-subword.bin from fasttext.cc, or train "
                             "vectors on your transcripts instead (leave the path empty).")
        kv = _load_fasttext(path)
        if kv.vector_size != dim:
            raise InputError(f"{path.name} has {kv.vector_size}-d vectors, the model needs {dim}-d.",
                             "Use 300-d FastText vectors (the fasttext.cc English models).")
        subword = hasattr(kv, "buckets_word")  # FastTextKeyedVectors embed unseen words too
        for i, w in enumerate(word_rows):
            if subword or w in kv.key_to_index:
                out[i + 2] = kv[w]
            else:
                found[i] = False
        if not found.all():
            log.info("%d of %d words are not in %s; they start from the UNK vector.",
                     int((~found).sum()), len(word_rows), path.name)
    elif sentences is not None:
        from gensim.models import FastText

        corpus = [[n for n in (normalize_word(w) for w in s) if n] for s in sentences]
        corpus = [s for s in corpus if s]
        if not corpus:
            raise InputError("No words to train word vectors on.",
                             "Pass transcripts with words, or a FastText vectors file.")
        types = len({w for s in corpus for w in s})
        # gensim's default 2M n-gram buckets would need 2.4 GB at 300-d; a small corpus has only
        # about 10-20 distinct n-grams per word type, so a few dozen buckets per type is plenty.
        buckets = int(min(2_000_000, max(10_000, 40 * types)))
        log.info("Training %d-d FastText vectors on %d sentences (%d word types, %d epochs, seed %d).",
                 dim, len(corpus), types, epochs, seed)
        model = FastText(sentences=corpus, vector_size=dim, min_count=1, window=5, epochs=epochs,
                         seed=seed, workers=1, bucket=buckets, hashfxn=_stable_hash)
        for i, w in enumerate(word_rows):
            out[i + 2] = model.wv[w]  # unseen words still get n-gram vectors
    else:
        raise InputError("Word vectors need either a FastText file or sentences to train on.",
                         "Pass fasttext_path=... (a .bin or .vec file) or the training transcripts.")

    rows = out[2:][found]
    if len(rows):
        out[UNK_INDEX] = rows.mean(axis=0)
    out[2:][~found] = out[UNK_INDEX]
    out[PAD_INDEX] = 0.0
    return out
