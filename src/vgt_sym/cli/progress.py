"""Progress of long runs (GA, report) on stderr: a tqdm bar on a terminal, log lines elsewhere.

The library reports progress through callbacks and prints nothing; :class:`Reporter` is the
callback ``progress(label, done, total)`` of :mod:`vgt_sym.report` (``reporter.steps(label)``
gives the ``progress(done, total)`` of :func:`vgt_sym.closed_loop.simulate`). Not on a
terminal (a CI log, a pipe) it writes a line when a step starts and then at most one every
``interval`` seconds, so a long run is never silent for long and a log does not fill with bars.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import TextIO

INTERVAL_S = 5.0  #: seconds between two progress lines when stderr is not a terminal


class Reporter:
    """``reporter(label, done, total)``: ``done`` of ``total`` units of step ``label`` are done.

    ``prefix`` starts every line (the subcommand); ``enabled=False`` (--quiet) shows nothing.
    ``tty`` defaults to whether ``stream`` is a terminal; ``clock`` is for tests.
    """

    def __init__(self, prefix: str, enabled: bool = True, stream: TextIO | None = None,
                 interval: float = INTERVAL_S, tty: bool | None = None,
                 clock: Callable[[], float] = time.monotonic):
        self.prefix = prefix
        self.enabled = enabled
        self.stream = sys.stderr if stream is None else stream
        self.interval = interval
        self.tty = _isatty(self.stream) if tty is None else tty
        self.clock = clock
        self._label: str | None = None
        self._bar = None
        self._started = 0.0
        self._last_line = 0.0

    def __call__(self, label: str, done: int, total: int) -> None:
        if not self.enabled:
            return
        if label != self._label and done >= total:
            return  # the end of an enclosing step (shown when it began) or an instant one
        now = self.clock()
        if label != self._label:
            self._begin(label, now)
        if self.tty:
            self._bar.total = total
            self._bar.update(done - self._bar.n)  # tqdm redraws at most every 0.1 s
            if done >= total:
                self._bar.refresh()  # the end is shown even when it came within 0.1 s
        elif 0 < done < total and now - self._last_line >= self.interval:
            self._line(f"{self.prefix}: {self._label}: {done}/{total} "
                       f"({100.0 * done / total:.0f} %), {now - self._started:.0f} s")
            self._last_line = now

    def steps(self, label: str) -> Callable[[int, int], None]:
        """The ``progress(done, total)`` callback of one step (the GA's signature)."""

        def progress(done: int, total: int) -> None:
            self(label, done, total)

        return progress

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        self._label = None

    def __enter__(self) -> Reporter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _begin(self, label: str, now: float) -> None:
        self.close()
        self._label = label
        self._started = self._last_line = now
        if self.tty:
            from tqdm import tqdm

            self._bar = tqdm(total=0, desc=f"{self.prefix}: {label}", unit="step",
                             leave=False, file=self.stream, dynamic_ncols=True)
        else:
            self._line(f"{self.prefix}: {label} ...")

    def _line(self, text: str) -> None:
        print(text, file=self.stream, flush=True)


def _isatty(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # no isatty, or a closed stream
        return False
