"""A one-line text progress bar on stderr for long command-line work."""

from __future__ import annotations

import sys
import time


class ProgressBar:
    """``bar(fraction, message)`` redraws ``[#####     ]  42.0 % message  (elapsed)``; ``bar.done()`` ends the line.

    Draws only when stderr is a terminal or when ``always`` is set (scripts and CI get a final line).
    """

    def __init__(self, width: int = 30, always: bool = False) -> None:
        self.width = width
        self.start = time.perf_counter()
        self.active = always or sys.stderr.isatty()
        self._last = ""

    def __call__(self, fraction: float, message: str = "") -> None:
        frac = min(max(float(fraction), 0.0), 1.0)
        self._last = message
        if not self.active:
            return
        bar = "#" * int(self.width * frac)
        el = time.perf_counter() - self.start
        sys.stderr.write(f"\r[{bar:<{self.width}}] {100 * frac:5.1f} % {message[:44]:<44} {el:6.1f} s")
        sys.stderr.flush()

    def done(self) -> None:
        el = time.perf_counter() - self.start
        if self.active:
            sys.stderr.write("\n")
        else:
            sys.stderr.write(f"done in {el:.1f} s{': ' + self._last if self._last else ''}\n")
        sys.stderr.flush()
