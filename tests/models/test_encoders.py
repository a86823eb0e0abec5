"""models/encoders.py: the raw-waveform encoder, the causal text encoder (TCN) and its causal conv."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from speech_gestures.errors import ModelError
from speech_gestures.models.config import PriorConfig
from speech_gestures.models.encoders import AudioEncoder, CausalConv1d, TextEncoder
from tiny_prior import TINY


def test_audio_encoder_paper_numbers_give_64_frames_without_interpolation():
    enc = AudioEncoder(PriorConfig())
    raw = enc.feat_extractor(torch.zeros(1, 1, 51200))
    assert raw.shape == (1, 32, 64)


def test_text_encoder_is_causal_and_word_vectors_load():
    torch.manual_seed(0)
    enc = TextEncoder(TINY).eval()
    ids = torch.randint(1, TINY.vocab_size, (2, TINY.frames))
    changed = ids.clone()
    changed[:, 9] = (changed[:, 9] % (TINY.vocab_size - 1)) + 1
    with torch.no_grad():
        a, b = enc(ids), enc(changed)
    assert a.shape == (2, TINY.frames, TINY.text_features)
    assert torch.allclose(a[:, :9], b[:, :9])
    assert not torch.allclose(a[:, 9:], b[:, 9:])

    vectors = np.arange(TINY.vocab_size * TINY.word_dim, dtype=np.float32).reshape(
        TINY.vocab_size, TINY.word_dim)
    enc.set_word_vectors(vectors)
    assert torch.equal(enc.embedding.weight[1:], torch.from_numpy(vectors[1:]))
    assert torch.count_nonzero(enc.embedding.weight[0]) == 0  # padding stays silent
    with pytest.raises(ModelError):
        enc.set_word_vectors(vectors[:-1])


@pytest.mark.parametrize("kernel,dilation,length", [(2, 1, 16), (2, 8, 16), (2, 16, 16), (2, 32, 16),
                                                     (3, 4, 10), (3, 9, 10)])
def test_causal_conv_equals_the_padded_and_chomped_conv(kernel, dilation, length):
    # Bai et al.'s form: pad both sides by (k - 1) * d, keep the first L outputs.
    torch.manual_seed(0)
    conv = CausalConv1d(6, 5, kernel, dilation)
    padded = torch.nn.Conv1d(6, 5, kernel, padding=(kernel - 1) * dilation, dilation=dilation)
    padded.load_state_dict(conv.state_dict())
    x = torch.randn(2, 6, length)
    with torch.no_grad():
        assert torch.allclose(conv(x), padded(x)[..., :length], atol=1e-6)
