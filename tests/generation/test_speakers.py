"""Speaker (style) conditioning from the sampling settings to the CLI and the engine: a tiny model
trained on a BEAT2-layout corpus of three speakers (tests/support/common.py speaker_model) samples other
tokens for another speaker with the same seed, the default is the model's first speaker, one
loaded model serves every speaker, and an unknown name is an InputError naming the known ones."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest

from common import SPEAKERS
from speech_gestures.core.cli import main
from speech_gestures.core.engine.client import EngineClient
from speech_gestures.core.engine.server import _Server
from speech_gestures.errors import InputError
from speech_gestures.sampling_settings import SamplingSettings

CLIP = "2_scott_0_1_1"


@pytest.fixture()
def clip(shared_data):
    """(audio, TextGrid) of the real BEAT2 recording (64 s)."""
    return str(shared_data / "beat2" / f"{CLIP}.wav"), str(shared_data / "beat2" / f"{CLIP}.TextGrid")


def test_speaker_is_a_sampling_setting():
    assert SamplingSettings().speaker is None
    assert SamplingSettings(speaker="").speaker is None  # an empty menu / field: the model's first
    assert SamplingSettings(speaker="4_lawrence").replace(seed=3).speaker == "4_lawrence"
    assert SamplingSettings.from_mapping({"speaker": "6_carla"}).to_dict()["speaker"] == "6_carla"
    for bad in (7, ["2_scott"], "a\nb", "x" * 500):
        with pytest.raises(InputError, match="speaker must be a speaker name"):
            SamplingSettings(speaker=bad)


def _cli_tokens(out, audio, transcript, model, *extra) -> dict:
    argv = ["generate", "--audio", audio, "--transcript", transcript, "--model", str(model), "--out", str(out),
            "--candidates", "2", "--seed", "3", "--quiet", *extra]
    assert main(argv) == 0
    return json.loads((out / "tokens.json").read_text())


def test_cli_speakers_sample_other_tokens_with_the_same_seed(speaker_model, clip, tmp_path, capsys):
    audio, transcript = clip
    runs = {s: _cli_tokens(tmp_path / s, audio, transcript, speaker_model, "--speaker", s) for s in SPEAKERS[:2]}
    default = _cli_tokens(tmp_path / "default", audio, transcript, speaker_model)
    a, b = (np.array(runs[s]["tokens"]["candidate_1"]) for s in SPEAKERS[:2])
    assert a.shape == b.shape == (321, 4)  # 64.1 s of speech: 321 slots of 0.2 s
    # The speaker embedding changes the sampled gestures (a few percent of the tokens after the
    # tiny model's 3 epochs: once a token differs, the rest of its window follows another path).
    assert (a != b).any()
    assert [runs[s]["speaker"] for s in SPEAKERS[:2]] == SPEAKERS[:2]
    # No --speaker: the model's first speaker, the same takes as naming it.
    assert default["speaker"] == SPEAKERS[0] and default["tokens"] == runs[SPEAKERS[0]]["tokens"]
    # An unknown name: exit status 2, the known names in the message, nothing written.
    capsys.readouterr()
    assert main(["generate", "--audio", audio, "--model", str(speaker_model), "--out", str(tmp_path / "bad"),
                 "--speaker", "9_nobody", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "9_nobody" in err and "2_scott, 4_lawrence, 6_carla" in err, err
    assert not (tmp_path / "bad" / "tokens.json").exists()


def test_engine_process_reports_the_speakers_and_samples_each(speaker_model, tiny_model, clip, tmp_path):
    audio, transcript = clip
    c = EngineClient(env={"OMP_NUM_THREADS": "1"})
    try:
        info = c.request("load", model=str(speaker_model), timeout=300)
        assert info["speakers"] == SPEAKERS and info["default_speaker"] == SPEAKERS[0]
        single = c.request("load", model=str(tiny_model), timeout=300)  # trained on one BEAT2 take
        assert single["speakers"] == ["2_scott"]
        args = dict(model=str(speaker_model), audio=audio, transcript=transcript, start=0.0, end=16.0, candidates=1,
                    seed=5, fps=20.0)
        tokens, results = {}, {}
        for name in (None, *SPEAKERS[1:]):
            out = tmp_path / f"{name}.npz"
            extra = {} if name is None else {"speaker": name}  # absent: a protocol 2 client of before
            results[name] = c.request("generate", out=str(out), timeout=300, **args, **extra)
            tokens[name] = np.load(out)["tokens"][0]
        assert results[None]["speaker"] == SPEAKERS[0] and results["6_carla"]["speaker"] == "6_carla"
        assert results[None]["speakers"] == SPEAKERS
        assert not np.array_equal(tokens[None], tokens["4_lawrence"])
        assert not np.array_equal(tokens["4_lawrence"], tokens["6_carla"])
        # A reroll with the take's speaker: only the slot changes, and the speaker is the one asked for.
        rr = c.request("reroll", out=str(tmp_path / "rr.npz"), timeout=300, **args, speaker="6_carla",
                       tokens=tokens["6_carla"].tolist(), slots=[7])
        new = np.load(tmp_path / "rr.npz")["tokens"][0]
        assert rr["speaker"] == "6_carla"
        np.testing.assert_array_equal(np.delete(new, 7, 0), np.delete(tokens["6_carla"], 7, 0))
        with pytest.raises(InputError) as err:
            c.request("generate", out=str(tmp_path / "x.npz"), timeout=300, **args, speaker="9_nobody")
        assert "'speaker'" in err.value.message and "2_scott, 4_lawrence, 6_carla" in err.value.message
        assert c.request("ping", timeout=60)["pid"]  # still serving
    finally:
        c.stop()


def test_one_loaded_model_serves_every_speaker(speaker_model, clip, tmp_path):
    """Switching speaker between requests reuses the engine's Generator (no reload)."""
    audio, transcript = clip
    server = _Server(io.StringIO())
    base = dict(cmd="generate", model=str(speaker_model), audio=audio, transcript=transcript, end=6.4,
                candidates=1, seed=1, fps=20.0)
    first = server.handle(dict(base, id=1, speaker="2_scott", out=str(tmp_path / "a.npz")))
    gen = next(iter(server.generators.values()))
    second = server.handle(dict(base, id=2, speaker="6_carla", out=str(tmp_path / "b.npz")))
    assert (first["speaker"], second["speaker"]) == ("2_scott", "6_carla")
    assert list(server.generators.values()) == [gen]
    # A speaker that is no name at all fails when the request is parsed, naming the field.
    with pytest.raises(InputError, match="speaker must be a speaker name"):
        server.handle(dict(base, id=3, speaker=4, out=str(tmp_path / "c.npz")))
