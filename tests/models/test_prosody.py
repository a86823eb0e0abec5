"""Prosody tracks beside the waveform encoder, and condition dropout for guidance (models/prosody.py,
models/rq_transformer.py), on real BEAT2 speech."""

import numpy as np
import pytest
import torch

from speech_gestures.core.speech.audio import load_audio
from speech_gestures.core.speech.transcript import load_transcript
from speech_gestures.errors import InputError, ModelError
from speech_gestures.models.config import PriorConfig
from speech_gestures.models.prosody import ProsodyFeatures
from speech_gestures.models.rq_transformer import RQTransformer

TINY = dict(width=64, heads=4, temporal_layers=1, depth_layers=1, tcn_blocks=2, tcn_channels=32)


@pytest.fixture(scope="module")
def windows(shared_data):
    """Twelve 3.2 s windows of real speech and a per-frame 'a word is spoken' mask (12, 64)."""
    wav = load_audio(shared_data / "beat2" / "2_scott_0_2_2.wav")[: 51200 * 12].astype(np.float32)
    words = load_transcript(shared_data / "beat2" / "2_scott_0_2_2.TextGrid")
    t = np.arange(12 * 64) / 20.0
    spoken = np.zeros(len(t), bool)
    for w in words:
        spoken |= (t >= w.start) & (t < w.end)
    return torch.from_numpy(wav.reshape(12, 51200)), spoken.reshape(12, 64)


def test_prosody_tracks_tell_speech_from_silence(windows):
    wav, spoken = windows
    tracks = ProsodyFeatures(PriorConfig(prosody=("rms", "onset"), **TINY)).tracks_of(wav).numpy()  # (12, 2, 64)
    assert tracks.shape == (12, 2, 64) and np.isfinite(tracks).all()
    for i, name in enumerate(("rms", "onset")):
        inside, outside = tracks[:, i][spoken], tracks[:, i][~spoken]
        assert inside.mean() > outside.mean() + 0.5, (name, inside.mean(), outside.mean())
    # Silence is silent (fixed standardisation, not per window): a zeroed window is far below speech.
    zero = ProsodyFeatures(PriorConfig(prosody=("rms",), **TINY)).tracks_of(torch.zeros(1, 51200)).numpy()
    assert zero.max() < tracks[:, 0][spoken].mean() - 2


def test_prosody_joins_the_condition_and_the_paper_model_has_none(windows):
    wav, _ = windows
    ids = torch.zeros(2, 64, dtype=torch.long)
    with_p = RQTransformer(PriorConfig(prosody=("rms", "onset"), prosody_features=8, **TINY))
    assert with_p.condition(wav[:2], ids).shape == (2, 64, 32 + 8 + 32)
    paper = RQTransformer(PriorConfig(**TINY))
    assert paper.prosody is None and paper.condition(wav[:2], ids).shape == (2, 64, 64)
    assert not any(k.startswith("prosody.") for k in paper.state_dict())  # old checkpoints load as they are
    with pytest.raises(ModelError, match="prosody"):
        RQTransformer(PriorConfig(prosody=("pitchh",), **TINY))


def test_condition_dropout_only_while_training_and_only_with_a_null_condition(windows):
    wav, _ = windows
    torch.manual_seed(0)
    m = RQTransformer(PriorConfig(cond_dropout=0.5, **TINY))
    with torch.no_grad():
        m.null_cond.fill_(7.0)
    cond = torch.randn(64, 64, 64)
    m.train()
    dropped = (m.drop_condition(cond) == 7.0).all(dim=(1, 2))
    assert 16 < int(dropped.sum()) < 48  # about half of the windows
    m.eval()
    assert torch.equal(m.drop_condition(cond), cond)
    assert m.unconditional(3).shape == (3, 64, 64) and m.guidable
    plain = RQTransformer(PriorConfig(**TINY))
    assert not plain.guidable and torch.equal(plain.train().drop_condition(cond), cond)
    with pytest.raises(InputError, match="condition dropout"):
        plain.unconditional(1)


def _guided_model():
    torch.manual_seed(1)
    m = RQTransformer(PriorConfig(cond_dropout=0.1, codebook_size=32, **TINY)).eval()
    with torch.no_grad():
        m.null_cond.normal_()  # a "no speech" condition unlike the speech ones
    return m


def test_guidance_is_seeded_cached_like_uncached_and_keeps_locks():
    from speech_gestures.models.sampling import sample_codes

    m = _guided_model()
    cond = torch.randn(3, 64, 64)  # 3 windows
    locked = torch.full((6, 16, 4), -1, dtype=torch.long)  # 2 candidates x 3 windows
    locked[:, 0] = 5
    locked[1, 7, 2] = 9

    def run(s, cache=True, seed=0):
        gen = torch.Generator().manual_seed(seed)
        return sample_codes(m, cond, locked, top_k=8, generator=gen, use_cache=cache, candidates=2, guidance=s)

    a = run(3.0)
    assert torch.equal(a, run(3.0)) and torch.equal(a, run(3.0, cache=False))
    assert (a[:, 0] == 5).all() and a[1, 7, 2] == 9
    assert not torch.equal(a, run(1.0))  # guidance changes what is drawn
    assert torch.equal(run(1.0), sample_codes(m, cond, locked, top_k=8, generator=torch.Generator().manual_seed(0),
                                              candidates=2))  # 1 is no guidance at all
    # Strong guidance towards the speech condition differs from guidance towards "no speech" (s = 0).
    assert not torch.equal(run(0.0), a)
