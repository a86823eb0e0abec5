"""Timed words (core/speech/words.py): the word at each model frame and where each word starts."""

import numpy as np

def test_word_start_frames_marks_each_words_first_frame():
    from speech_gestures.core.speech.words import Word, word_start_frames, words_to_frames

    words = [Word("um", 0.0, 0.32), Word("zorblat", 0.32, 0.61), Word("quux", 0.61, 0.9), Word("x", 2.0, 2.01)]
    got = word_start_frames(words, 20, fps=20.0)
    assert np.flatnonzero(got).tolist() == [0, 7, 13]  # "x" covers no frame time; 0.32 s -> frame 7 (0.35 s)
    frames = words_to_frames(words, 20, 20.0)
    assert all(frames[i] is not None and (i == 0 or frames[i - 1] != frames[i]) for i in np.flatnonzero(got))
    # A window starting inside a word: its first frame is a start, as the model's id-change rule has it.
    assert np.flatnonzero(word_start_frames(words, 10, fps=20.0, start=0.4)).tolist() == [0, 5]
