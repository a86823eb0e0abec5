"""Speech dynamics (core/generation/speech_gain.py) and the decoder-noise smoothing, on real speech."""

import numpy as np
import pytest

from speech_gestures.core.speech.audio import load_audio
from speech_gestures.core.generation.speech_gain import apply_speech_dynamics, speech_activity, speech_level_db, word_spans
from speech_gestures.core.motion.clip import smooth_frames
from speech_gestures.core.motion.rotations import aa_to_quat, quat_to_aa
from speech_gestures.core.speech.transcript import load_transcript


def test_speech_activity_follows_the_words_and_ignores_the_recording_level(shared_data):
    wav = load_audio(shared_data / "beat2" / "2_scott_0_2_2.wav")
    words = load_transcript(shared_data / "beat2" / "2_scott_0_2_2.TextGrid")
    wav = wav.copy()
    wav[20 * 16000:23 * 16000] = 0.0  # the speaker stops for 3 s (scott hardly pauses: his gaps are < 0.7 s)
    n = int(len(wav) / 16000 * 20)
    act = speech_activity(wav, n)
    t = np.arange(n) / 20
    spoken = np.zeros(n, bool)
    for w in words:
        spoken |= (t >= w.start) & (t < w.end) & ((t < 20) | (t >= 23))
    quiet = (t >= 20.5) & (t < 22.5)
    assert act[spoken].mean() > 0.85 and act[quiet].max() < 0.1, (act[spoken].mean(), act[quiet].max())
    np.testing.assert_allclose(speech_activity(0.1 * wav, n), act, atol=1e-3)  # level-independent
    assert speech_activity(np.zeros_like(wav), n).max() < 0.01  # digital silence
    # The level a request measured once is the one the activity would measure; a louder reference
    # (speech 20 dB louder than this) makes the same recording read as quieter.
    np.testing.assert_array_equal(speech_activity(wav, n, level_db=speech_level_db(wav)), act)
    assert speech_activity(wav, n, level_db=speech_level_db(wav) + 20.0)[spoken].mean() < act[spoken].mean() - 0.1


def test_a_timed_transcripts_pauses_are_silence_in_a_noisy_recording(shared_data):
    """The MFA corpus recording's pauses are only ~3 dB below its words: the recording alone calls
    them speech; with the TextGrid's word times they are silent, while the words stay spoken, and
    beyond the transcript's first and last word the recording decides as without one."""
    wav = load_audio(shared_data / "speech" / "acoustic_corpus.wav")
    words = load_transcript(shared_data / "speech" / "acoustic_corpus.TextGrid")
    n = int(len(wav) / 16000 * 20)
    t = (np.arange(n) + 0.5) / 20
    spans = word_spans(words)
    gaps = [(a, b) for (_, a), (b, _) in zip(spans[:-1], spans[1:]) if b - a >= 0.6]
    assert gaps, spans
    middle = np.zeros(n, bool)
    for a, b in gaps:
        middle |= (t >= a + 0.3) & (t < b - 0.3)  # the pause, away from the hold and smoothing
    spoken = np.zeros(n, bool)
    for a, b in spans:
        spoken |= (t >= a + 0.1) & (t < b - 0.1)
    alone, timed = speech_activity(wav, n), speech_activity(wav, n, words=spans)
    assert alone[middle].mean() > 0.9  # what the recording's energy says
    assert timed[middle].max() < 0.1, timed[middle].max()
    assert timed[spoken].mean() > 0.9 and np.abs(timed[spoken] - alone[spoken]).mean() < 0.05
    outside = (t < spans[0, 0] - 0.5) | (t >= spans[:, 1].max() + 0.5)
    np.testing.assert_array_equal(timed[outside], alone[outside])
    # A reroll's frames get the whole clip's values.
    np.testing.assert_allclose(speech_activity(wav, n, frames=(100, 180), words=spans), timed[100:180], atol=1e-12)


def test_dynamics_calm_silence_and_keep_speech():
    rng = np.random.default_rng(0)
    aa = np.cumsum(rng.normal(0, 0.03, (1, 200, 21, 3)), axis=1)
    q = aa_to_quat(aa)
    base = aa_to_quat(np.zeros((21, 3)))
    activity = np.r_[np.ones(100), np.zeros(100)]
    out = apply_speech_dynamics(q, base, activity, quiet=0.3)
    np.testing.assert_allclose(np.abs(np.sum(out[:, :100] * q[:, :100], -1)), 1.0, atol=1e-9)  # speech: as is
    np.testing.assert_allclose(quat_to_aa(out[:, 100:]), 0.3 * aa[:, 100:], atol=1e-6)  # silence: 30 %
    assert apply_speech_dynamics(q, base, activity, quiet=1.0) is q


def test_smoothing_removes_frame_noise_and_keeps_strokes():
    t = np.arange(200) / 20
    stroke = np.sin(2 * np.pi * 0.8 * t)  # a gesture-like 1.25 s cycle
    noise = np.random.default_rng(1).normal(0, 0.05, 200)
    x = (stroke + noise)[None, :, None]
    y = smooth_frames(x, 1.0)[0, :, 0]
    assert np.abs(np.diff(y, 3)).mean() < 0.3 * np.abs(np.diff(x[0, :, 0], 3)).mean()
    assert np.abs(y - stroke)[5:-5].max() < 0.2
    assert smooth_frames(x, 0.0) is x


@pytest.mark.slow
def test_speech_gain_setting_scales_the_calming_and_leaves_the_tokens(shared_data):
    """The "Calm in pauses" setting: 0 is the model's motion alone (the decoded rotations as they
    are), 1 the full calming; tokens do not depend on it without beat search."""
    from speech_gestures.core.generation.generator import Generator
    from speech_gestures.core.speech.audio import load_audio
    from speech_gestures.core.speech.transcript import load_transcript
    from speech_gestures.sampling_settings import SamplingSettings
    from speech_gestures.errors import InputError

    wav = load_audio(shared_data / "beat2" / "2_scott_0_2_2.wav")[: 16000 * 20]
    words = [w for w in load_transcript(shared_data / "beat2" / "2_scott_0_2_2.TextGrid", wav) if w.end < 20]
    gen = Generator()
    takes = {g: gen.generate(wav, words, SamplingSettings(candidates=2, seed=3, beat_choices=1, speech_gain=g), fps=20.0)
             for g in (0.0, 0.5, 1.0)}
    for g in (0.5, 1.0):
        np.testing.assert_array_equal(takes[g].tokens, takes[0.0].tokens)
    # Distance from the model's mean pose, inside pauses: largest with the gain off.
    base = gen.decoder.mean_pose
    t = (np.arange(takes[0.0].num_frames) + 0.5) / 20.0
    speaking = np.zeros(len(t), bool)
    for w in words:
        speaking |= (t >= w.start - 0.2) & (t < w.end + 0.2)
    def away(q):
        return np.abs(np.sum(q[:, ~speaking] * base, -1)).mean()  # |cos| of half the angle: 1 = at the mean
    assert (~speaking).sum() >= 10, (~speaking).sum()
    assert away(takes[0.0].quats) < away(takes[0.5].quats) < away(takes[1.0].quats)
    # Strength 0 leaves the decoded motion as it is.
    plan = gen._plan(wav, 20.0, None, 2)[2]
    raw = gen.decoder.decode(takes[0.0].tokens, plan)
    np.testing.assert_allclose(np.abs(np.sum(takes[0.0].quats * raw[:, :takes[0.0].num_frames], -1)), 1.0, atol=1e-4)
    for bad in (-0.1, 1.5, float("nan"), "high"):
        with pytest.raises(InputError, match="speech_gain"):
            SamplingSettings(speech_gain=bad)


def test_level_gain_brings_the_speech_level_there_and_leaves_silence_alone(shared_data):
    from speech_gestures.core.generation.speech_gain import level_gain

    wav = load_audio(shared_data / "speech" / "acoustic_corpus.wav")  # about -21 dBFS
    for target in (-30.0, -17.0, -8.0):
        assert abs(speech_level_db(wav * level_gain(wav, target)) - target) < 0.01, target
    assert abs(speech_level_db(0.1 * wav) - (speech_level_db(wav) - 20.0)) < 0.01  # a gain shifts the level
    assert level_gain(0.1 * wav, -17.0) == pytest.approx(10.0 * level_gain(wav, -17.0), rel=1e-4)
    silence = np.full(16000 * 4, 1e-4, np.float32)  # -80 dBFS hiss: no speech, never raised into noise
    assert level_gain(silence, -17.0) == 1.0
    faint = wav * np.float32(10.0 ** ((-49.0 - speech_level_db(wav)) / 20.0))  # speech at -49 dBFS
    assert abs(speech_level_db(faint * level_gain(faint, -8.0)) - (-49.0 + 40.0)) < 0.01  # raised by 40 dB at most


@pytest.mark.slow
def test_the_bundled_prior_hears_a_quiet_recording_as_a_loud_one(shared_data):
    """The prior reacts to loudness (a recording 10 dB quieter lost all its listening before:
    docs/performance.md, "Speech level"); at its heard level the same speech gives the same tokens."""
    from speech_gestures.core.generation.generator import Generator
    from speech_gestures.sampling_settings import SamplingSettings

    wav = load_audio(shared_data / "beat2" / "2_scott_0_2_2.wav")[: 16000 * 12]
    words = load_transcript(shared_data / "beat2" / "2_scott_0_2_2.TextGrid")
    gen = Generator(None)
    assert gen.prior.cfg.heard_level_db == -17.0
    settings = SamplingSettings(candidates=2, seed=3)
    loud, quiet = (gen.generate(w, words, settings, fps=20.0) for w in (wav, 0.3 * wav))
    np.testing.assert_array_equal(loud.tokens, quiet.tokens)
    np.testing.assert_allclose(loud.quats, quiet.quats, atol=1e-4)  # the calming measures the level itself too
