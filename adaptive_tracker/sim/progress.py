"""Progress of long offline work on a terminal: one line, rewritten, with a count.

Shown on stderr only when stdout is a terminal, so ``simulate --report > results.txt`` and
CI logs stay exactly the report.
"""

import sys
from typing import Optional, TextIO


class Progress:
    """``step(what)`` shows ``label k/total: what``; ``close()`` clears the line.

    ``enabled`` None: on when ``sys.stdout`` is a terminal.
    """

    def __init__(self, total: int, label: str, stream: Optional[TextIO] = None,
                 enabled: Optional[bool] = None):
        self.total, self.label, self.done = total, label, 0
        self.stream = stream or sys.stderr
        self.enabled = sys.stdout.isatty() if enabled is None else enabled
        self._width = 0

    def _show(self, text: str) -> None:
        if self.enabled:
            pad = max(0, self._width - len(text))
            self.stream.write('\r' + text + ' ' * pad)
            self.stream.flush()
            self._width = len(text)

    def step(self, what: str = '') -> None:
        """Count one unit of work, described by ``what``."""
        self.done += 1
        self._show(f'{self.label} {self.done}/{self.total}' + (f': {what}' if what else ''))

    def fraction(self, value: float, what: str = '') -> None:
        """Show a fraction of the work done, in percent of ``total``."""
        done = min(self.total, int(value * self.total))
        if done != self.done:
            self.done = done
            self._show(f'{self.label} {done}/{self.total} %' + (f': {what}' if what else ''))

    def close(self) -> None:
        """Clear the line (nothing if disabled)."""
        if self.enabled and self._width:
            self.stream.write('\r' + ' ' * self._width + '\r')
            self.stream.flush()
