"""``python -m speech_gestures`` = the ``speech-gestures`` command line tool."""

import sys

from .core.cli import main

sys.exit(main())
