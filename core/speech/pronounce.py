"""Pronunciations (ARPAbet phones) for words a pronouncing dictionary lacks: numbers, compounds, names.

The aligner (core/speech/alignment.py) needs phones for every word of the text. A word CMUdict does
not know is read, in this order, as a number ("42" -> forty two), as a run of dictionary words
("gesturebot" -> gesture bot, "y'know" -> y know), or by letter-to-sound rules (names, typos).
An approximate pronunciation is enough: the aligner only has to find where the word's sounds are.
"""

from __future__ import annotations

import re
from typing import Callable

Lookup = Callable[[str], "str | None"]
"""A dictionary: word (lower case) -> space-separated phones, or None when it lacks the word."""

_ONES = ("zero one two three four five six seven eight nine ten eleven twelve thirteen fourteen "
         "fifteen sixteen seventeen eighteen nineteen").split()
_TENS = "_ _ twenty thirty forty fifty sixty seventy eighty ninety".split()
_SCALES = ((10 ** 9, "billion"), (10 ** 6, "million"), (1000, "thousand"), (100, "hundred"))


def number_words(n: int) -> list[str]:
    """English words of a non-negative integer: 1905 -> one thousand nine hundred five.

    Years are not read as pairs ("nineteen oh five"); the sounds differ little for timing.
    """
    if n < 20:
        return [_ONES[n]]
    if n < 100:
        return [_TENS[n // 10]] + ([_ONES[n % 10]] if n % 10 else [])
    for scale, name in _SCALES:
        if n >= scale:
            rest = n % scale
            return number_words(n // scale) + [name] + (number_words(rest) if rest else [])
    raise AssertionError("unreachable")


def _digit_words(word: str) -> list[str] | None:
    """'42' -> [forty, two]; '3.5' -> [three, point, five]; '5th' -> [five, th]; None without digits."""
    parts = re.findall(r"\d+|[a-z]+", word)
    if not parts or not any(p.isdigit() for p in parts):
        return None
    out: list[str] = []
    for p in parts:
        if p.isdigit():
            # Long digit strings (phone numbers, codes) are read digit by digit.
            out += number_words(int(p)) if len(p) <= 9 else [_ONES[int(c)] for c in p]
        else:
            out.append(p)
    return out


# Letter-to-sound rules: longest grapheme first. Vowels take their most common short value.
_RULES = sorted({
    "tch": "CH", "sch": "S K", "igh": "AY", "eau": "OW", "tion": "SH AH N", "sion": "ZH AH N",
    "ch": "CH", "sh": "SH", "th": "TH", "ph": "F", "wh": "W", "ck": "K", "ng": "NG", "qu": "K W",
    "gh": "G", "kn": "N", "wr": "R", "ee": "IY", "ea": "IY", "oo": "UW", "ou": "AW", "ow": "OW",
    "oi": "OY", "oy": "OY", "ai": "EY", "ay": "EY", "ei": "EY", "ey": "IY", "au": "AO", "aw": "AO",
    "ie": "IY", "oa": "OW", "ue": "UW", "ew": "UW", "er": "ER", "ir": "ER", "ur": "ER", "ar": "AA R",
    "or": "AO R", "a": "AE", "b": "B", "c": "K", "d": "D", "e": "EH", "f": "F", "g": "G", "h": "HH",
    "i": "IH", "j": "JH", "k": "K", "l": "L", "m": "M", "n": "N", "o": "AA", "p": "P", "q": "K",
    "r": "R", "s": "S", "t": "T", "u": "AH", "v": "V", "w": "W", "x": "K S", "y": "IY", "z": "Z",
}.items(), key=lambda kv: -len(kv[0]))


def letter_to_sound(word: str) -> str:
    """Phones from spelling by greedy longest-grapheme rules ('' for a word with no Latin letters)."""
    w = re.sub(r"[^a-z]", "", word.lower())
    if len(w) > 3 and w.endswith("e") and w[-2] not in "aeiouy":
        w = w[:-1]  # silent final e: "blake" -> B L AE K
    phones: list[str] = []
    i = 0
    while i < len(w):
        for g, p in _RULES:
            if w.startswith(g, i):
                # A doubled consonant is one sound ("ll", "tt").
                if not (len(g) == 1 and i > 0 and w[i - 1] == g and g not in "aeiou"):
                    phones.append(p)
                i += len(g)
                break
    return " ".join(phones)


def _split_known(word: str, lookup: Lookup, min_part: int = 2) -> list[str] | None:
    """The fewest dictionary words (each at least ``min_part`` letters, one letter at the ends)
    that spell ``word``, or None. Dynamic programming over split points: O(len^2) lookups."""
    n = len(word)
    best: list[list[str] | None] = [None] * (n + 1)  # best[i]: fewest parts spelling word[:i]
    best[0] = []
    for i in range(1, n + 1):
        for j in range(i):
            part = word[j:i]
            if best[j] is None or (len(part) < min_part and 0 < j and i < n) or lookup(part) is None:
                continue
            if best[i] is None or len(best[j]) + 1 < len(best[i]):
                best[i] = best[j] + [part]
    parts = best[n]
    return parts if parts and len(parts) <= 3 else None


def pronounce(word: str, lookup: Lookup) -> str:
    """Space-separated ARPAbet phones for a normalised ``word`` the dictionary lacks ('' if none).

    Numbers become number words, compounds their dictionary parts, anything else letter-to-sound.
    """
    pieces = _digit_words(word)
    if pieces is None:
        pieces = [p for p in re.split(r"'+", word) if p]  # "y'know" -> y, know
    phones: list[str] = []
    for piece in pieces:
        known = lookup(piece)
        if known is None:
            parts = _split_known(piece, lookup)
            known = " ".join(lookup(p) for p in parts) if parts else letter_to_sound(piece)
        if known:
            phones.append(known)
    return " ".join(phones)
