"""core/speech/pronounce.py: pronunciations of words the dictionary lacks (numbers, compounds, letters)."""

from __future__ import annotations

from speech_gestures.core.speech.pronounce import letter_to_sound, number_words, pronounce


def test_pronunciations_for_words_the_dictionary_lacks() -> None:
    cmu = {"forty": "F AO R T IY", "two": "T UW", "gesture": "JH EH S CH ER", "bot": "B AA T",
           "y": "W AY", "know": "N OW", "th": "T IY EY CH"}.get
    assert number_words(42) == ["forty", "two"]
    assert number_words(1905) == ["one", "thousand", "nine", "hundred", "five"]
    assert number_words(2_000_013) == ["two", "million", "thirteen"]
    assert pronounce("42", cmu) == "F AO R T IY T UW"
    assert pronounce("gesturebot", cmu) == "JH EH S CH ER B AA T"
    assert pronounce("y'know", cmu) == "W AY N OW"
    assert letter_to_sound("blake") == "B L AE K"  # silent final e
    assert letter_to_sound("shelley") == "SH EH L IY"  # one L for "ll"
    assert pronounce("日本", cmu) == ""
