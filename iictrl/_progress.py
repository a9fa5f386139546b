"""Progress of long computations: campaigns and batches (internal).

On a terminal a bar (tqdm's when installed, else a plain one); elsewhere
a line on the ``iictrl`` logger every few seconds.
"""

import logging
import sys
import time

_LOG = logging.getLogger("iictrl")

__all__ = ["Progress", "progress_mode"]


class Progress:
    """Progress of a long computation: a campaign's stored chunks, a
    batch's output samples or finished cases.

    On a terminal, a bar with the rate and the time left: tqdm's when tqdm
    is installed (optional extra ``iictrl[progress]``), else a plain one.
    Elsewhere (a log file, CI, a notebook), one line ``done/total cases,
    rate, ETA`` on the ``iictrl`` logger every `every` seconds and at the
    end (with `final`; else the end is logged only after an earlier
    line, so that short runs stay quiet). A campaign's unit of progress is
    the chunk (the cases of a chunk finish together in one worker).

    Parameters
    ----------
    total : int
        Cases to run.
    mode : {'bar', 'log', None}
        None reports nothing.
    every : float, optional
        Seconds between log lines (default 10).
    stream : file, optional
        Where the bar goes (default sys.stderr).
    unit : str, optional
        What is counted, singular (default 'case').
    label : str, optional
        The log line's prefix (default 'campaign').
    final : bool, optional
        Log the end even when no line came before (default True).
    """

    def __init__(self, total, mode, every=10.0, stream=None, unit="case",
                 label="campaign", final=True):
        self.total, self.mode, self.every = int(total), mode, float(every)
        self.unit, self.label, self.final = unit, label, final
        self.logged = False
        self.stream = sys.stderr if stream is None else stream
        self.t0 = self.last = time.perf_counter()
        self.done = 0
        self._bar = None
        if mode == "bar":
            try:
                from tqdm import tqdm
            except ImportError:
                pass
            else:
                self._bar = tqdm(total=self.total, unit=self.unit,
                                 file=self.stream, dynamic_ncols=True)

    def line(self):
        """``'done/total cases, rate/s, ETA s'`` now."""
        rate = self.done / max(time.perf_counter() - self.t0, 1e-9)
        eta = (self.total - self.done) / rate if rate > 0 else float("inf")
        return (f"{self.done}/{self.total} {self.unit}s, {rate:.2f}/s, "
                f"ETA {eta:.0f} s")

    def update(self, done):
        """`done` cases are finished (stored or recorded as failed)."""
        step, self.done = done - self.done, done
        now = time.perf_counter()
        if self.mode == "log":
            end = done >= self.total and (self.final or self.logged)
            if now - self.last >= self.every or end:
                _LOG.info("%s: %s", self.label, self.line())
                self.last = now
                self.logged = True
        elif self._bar is not None:
            self._bar.update(step)
        elif self.mode == "bar":
            width = 30
            fill = int(width * done / max(self.total, 1))
            self.stream.write(f"\r[{'#' * fill}{' ' * (width - fill)}] "
                              f"{self.line()} ")
            self.stream.flush()

    def close(self):
        """End the bar (a log line needs no end)."""
        if self._bar is not None:
            self._bar.close()
        elif self.mode == "bar" and self.done:
            self.stream.write("\n")
            self.stream.flush()


def progress_mode(progress):
    """'bar' on a terminal, 'log' elsewhere (progress None), 'bar' for
    True, None for False."""
    if progress is None:
        return "bar" if sys.stderr.isatty() else "log"
    return "bar" if progress else None
