"""Training data on the real BEAT2 clip: triplets by stem, BEAT2 layout, split, mirror, windows."""

import numpy as np
import pytest

from speech_gestures.core.motion.normalizer import Normalizer
from speech_gestures.core.training.dataset import find_triplets, load_split, make_windows
from speech_gestures.errors import DataError


@pytest.fixture()
def beat2_layout(tmp_path, shared_data):
    """The real clip arranged as a BEAT2 release (smplxflame_30/, wave16k/, textgrid/), via symlinks."""
    src = shared_data / "beat2"
    for sub, ext in (("smplxflame_30", ".npz"), ("wave16k", ".wav"), ("textgrid", ".TextGrid")):
        (tmp_path / sub).mkdir()
        for f in src.glob("*" + ext):
            (tmp_path / sub / f.name).symlink_to(f)
    return tmp_path


def test_flat_folder_matches_by_stem_and_skips_speech_without_motion(shared_data):
    triplets = find_triplets(shared_data / "beat2")
    # 2_scott_0_2_2 .. 0_4_4 have speech and words but no motion: not training data.
    assert [t[0].stem for t in triplets] == ["2_scott_0_1_1"]
    assert triplets[0][1].suffix == ".wav" and triplets[0][2].suffix == ".TextGrid"


def test_beat2_release_layout(beat2_layout):
    triplets = find_triplets(beat2_layout)
    assert [t[0].parent.name for t in triplets] == ["smplxflame_30"]
    assert triplets[0][1].parent.name == "wave16k" and triplets[0][2].parent.name == "textgrid"


def test_no_triplets_is_a_clear_error(tmp_path, shared_data):
    with pytest.raises(DataError, match="does not exist"):
        find_triplets(tmp_path / "nope")
    (tmp_path / "take.npz").symlink_to(shared_data / "beat2" / "2_scott_0_1_1.npz")
    with pytest.raises(DataError, match="same stem"):
        find_triplets(tmp_path)


def test_split_in_time_mirror_and_windows(shared_data):
    train, val = load_split(shared_data / "beat2", 0.85, mirror=True)
    assert [c.name for c in train] == ["2_scott_0_1_1_train", "2_scott_0_1_1_mirror_train"]
    assert train[0].num_frames == 1080 and val[0].num_frames == 191  # 1271 frames at 20 fps
    # Validation words are re-timed to the validation part.
    assert val[0].words and val[0].words[0].start >= -0.5 and val[0].words[-1].end <= 191 / 20 + 0.5
    # The mirrored copy is a different motion (mirror_poses itself is checked in tests/motion/test_clip.py).
    assert not np.allclose(train[0].features, train[1].features)
    norm = Normalizer.fit(train)
    np.testing.assert_allclose(norm.denormalize(norm.normalize(train[0].features)), train[0].features, atol=1e-5)
    w = make_windows(train, norm, 64, 10)
    assert len(w) == 2 * ((1080 - 64) // 10 + 1) == 204
    assert w.features.shape == (204, 64, 126) and w.wav.shape == (204, 51200)
    assert sum(x is not None for x in w.frame_words[0]) > 0
    # Normalised over the training frames: zero mean, unit variance where the std is not floored.
    flat = w.features.reshape(-1, 126)
    assert np.abs(flat.mean(0)).max() < 0.2
