"""Synthetic held-out speech for confirming a listening choice: four passages read by four
espeak-ng voices (53-63 s each), their words aligned by ``speech-gestures align``.

No choice of the bundled model looked at these before issue 18's Calm in Pauses and speech-level
choices were confirmed on them (docs/performance.md, "Calm in Pauses" and "Speech level"). Their
prosody is a synthesiser's, not a person's: use them to confirm, beside real held-out speech.

    .venv/bin/python scripts/synthetic_speech.py OUT_DIR
    .venv/bin/python scripts/listening_study.py --audio OUT_DIR/t1.wav --transcript OUT_DIR/t1.TextGrid ...

Needs ``espeak-ng`` on the PATH (Debian: apt-get install espeak-ng).
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from pathlib import Path

# (voice, words per minute, pitch, gap between words in 10 ms units, text): what each recording says.
PASSAGES = [
    ("en-us", 160, 45, 4,
     "So here is the thing about cooking at home. Most people think it takes hours, but honestly, it doesn't. "
     "You pick three ingredients you like, maybe garlic, some tomatoes, and a bit of fresh basil. Then you just, "
     "you know, let them do the work. Heat the pan first. That is the part everyone forgets. A cold pan gives you "
     "soggy food, every single time. And then, when the oil starts to shimmer, you throw the garlic in, and you "
     "wait, maybe thirty seconds, no more. If it burns, start over. Really. It is bitter and it ruins everything. "
     "After that the tomatoes go in, and you press them down with a spoon until they fall apart. Salt, a little "
     "pepper, and the basil right at the end. That is dinner. Twenty minutes, one pan, and you did not have to "
     "follow a recipe at all."),
    ("en-us+f3", 165, 55, 3,
     "When I started running, I could not even finish a single mile. I remember stopping at the corner by the "
     "bakery, completely out of breath, and thinking, this is not for me. But I came back the next day. And the "
     "day after that. What changed was not my legs, it was my head. I stopped looking at the distance and started "
     "looking at the next tree, the next lamp post, the next car. Small goals. Tiny ones. By the end of the summer "
     "I was running five miles, three times a week, and I actually liked it. Now, people ask me for advice, and I "
     "always say the same thing. Go slower than you think you should. Much slower. If you can talk while you run, "
     "you are doing it right. Speed comes later. Patience comes first, and nobody wants to hear that part."),
    ("en-us+m3", 150, 40, 5,
     "Let me tell you why maps are so strange. Every flat map of the world is wrong, and I mean every one of them. "
     "You cannot peel an orange and press the skin flat without tearing it. The earth is the same. So map makers "
     "choose what to get wrong. Some keep the shapes of countries, but then Greenland looks as big as Africa, "
     "which it is not. Africa is about fourteen times larger. Others keep the areas right, but the shapes get "
     "stretched and squashed, and people say it looks ugly. There is no perfect answer. And here is the funny "
     "part. The map on your classroom wall was chosen for sailors, hundreds of years ago, because straight lines "
     "on it are constant compass directions. We still use it for everything else, just because we always have."),
    ("en-gb-x-rp+f2", 165, 60, 4,
     "Okay, so the meeting on Tuesday. I want to be clear about what we decided, because I think there was some "
     "confusion afterwards. First, the launch moves to March. Not February, March. We need those extra weeks for "
     "testing, and honestly, we need them for sleep too. Second, the design team owns the landing page now. If "
     "you have ideas, great, send them to Maria, but she makes the call. Third, and this is the big one, we are "
     "not adding any new features before launch. None. I know, I know, everyone has that one small thing they "
     "want to squeeze in. But small things are never small. They break other things. So write it down, put it on "
     "the list for April, and let us ship what we have. Any questions? No? Good. Thanks, everyone."),
]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("out", help="folder for t1..t4 .wav, .txt and .TextGrid")
    a = p.parse_args(argv)
    if shutil.which("espeak-ng") is None:
        print("espeak-ng is not installed (Debian: apt-get install espeak-ng)", file=sys.stderr)
        return 2
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    for i, (voice, wpm, pitch, gap, text) in enumerate(PASSAGES, 1):
        txt, wav = out / f"t{i}.txt", out / f"t{i}.wav"
        txt.write_text(text + "\n")
        subprocess.run(["espeak-ng", "-v", voice, "-s", str(wpm), "-p", str(pitch), "-g", str(gap),
                        "-f", str(txt), "-w", str(wav)], check=True)
        subprocess.run([sys.executable, "-m", "speech_gestures", "align", "--audio", str(wav),
                        "--transcript", str(txt), "--out", str(out / f"t{i}.TextGrid")], check=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
