"""Progress of long runs (a campaign's missions, a mission's ticks), drawn by tqdm.

On a terminal, one bar redrawn in place on stderr; elsewhere (a log file, CI) one plain line
per update, so that a log shows the progress without carriage returns.  Nothing else may
write to the terminal meanwhile: the campaign's workers and the fleet's nodes log into files.
"""
from __future__ import annotations

import io
import sys

from tqdm import tqdm


class Progress:
    def __init__(self, total: int, initial: int = 0, unit: str = "it", desc: str = "",
                 file=None, enabled: bool = True, lines_when_not_a_tty: bool = True):
        self.file = sys.stderr if file is None else file
        self.tty = bool(getattr(self.file, "isatty", lambda: False)())
        self.lines = enabled and not self.tty and lines_when_not_a_tty
        self.enabled = enabled and (self.tty or self.lines)
        # tqdm's ETA extrapolates the pace of this run only (from ``initial`` on)
        self.bar = tqdm(total=total, initial=initial, unit=unit, desc=desc,
                        file=self.file if self.tty else io.StringIO(), dynamic_ncols=self.tty,
                        ncols=None if self.tty else 90, leave=self.tty, disable=not self.enabled,
                        smoothing=0.1)
        self.failed = 0

    @property
    def n(self) -> int:
        return self.bar.n

    def _changed(self) -> None:
        if self.lines:
            print(str(self.bar), file=self.file, flush=True)

    def advance_to(self, n: int) -> None:
        """Move the bar to ``n`` (never back)."""
        if self.enabled and n > self.bar.n:
            self.bar.update(n - self.bar.n)
            self._changed()

    def step(self, done: bool = True) -> None:
        """One item finished: counted as done, or as failed (shown beside the bar)."""
        if done:
            self.bar.update(1)
        else:
            self.failed += 1
            self.bar.set_postfix_str(f"{self.failed} failed", refresh=False)
            self.bar.refresh()
        self._changed()

    def note(self, text: str) -> None:
        """A message on its own line, above the bar."""
        if self.tty and self.enabled:
            self.bar.write(text, file=self.file)
        else:
            print(text, file=self.file, flush=True)

    def close(self) -> None:
        self.bar.close()
