"""models/prosody.py: prosody tracks beside the waveform encoder, on real BEAT2 speech, and in the
prior's condition."""

import numpy as np
import pytest
import torch

from speech_gestures.core.speech.audio import load_audio
from speech_gestures.core.speech.transcript import load_transcript
from speech_gestures.errors import ModelError
from speech_gestures.models.config import PriorConfig
from speech_gestures.models.prosody import ProsodyFeatures
from speech_gestures.models.rq_transformer import RQTransformer
from tiny_prior import SMALL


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
    tracks = ProsodyFeatures(PriorConfig(prosody=("rms", "onset"), **SMALL)).tracks_of(wav).numpy()  # (12, 2, 64)
    assert tracks.shape == (12, 2, 64) and np.isfinite(tracks).all()
    for i, name in enumerate(("rms", "onset")):
        inside, outside = tracks[:, i][spoken], tracks[:, i][~spoken]
        assert inside.mean() > outside.mean() + 0.5, (name, inside.mean(), outside.mean())
    # Silence is silent (fixed standardisation, not per window): a zeroed window is far below speech.
    zero = ProsodyFeatures(PriorConfig(prosody=("rms",), **SMALL)).tracks_of(torch.zeros(1, 51200)).numpy()
    assert zero.max() < tracks[:, 0][spoken].mean() - 2


def test_prosody_joins_the_condition_and_the_paper_model_has_none(windows):
    wav, _ = windows
    ids = torch.zeros(2, 64, dtype=torch.long)
    with_p = RQTransformer(PriorConfig(prosody=("rms", "onset"), prosody_features=8, **SMALL))
    assert with_p.condition(wav[:2], ids).shape == (2, 64, 32 + 8 + 32)
    paper = RQTransformer(PriorConfig(**SMALL))
    assert paper.prosody is None and paper.condition(wav[:2], ids).shape == (2, 64, 64)
    assert not any(k.startswith("prosody.") for k in paper.state_dict())  # old checkpoints load as they are
    with pytest.raises(ModelError, match="prosody"):
        RQTransformer(PriorConfig(prosody=("pitchh",), **SMALL))
