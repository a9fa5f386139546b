"""Size limits checked before anything large is read or allocated."""

import os
import stat

__all__ = []

#: Largest parameter file read [bytes] (the full AHV table is about 3 kB).
MAX_PARAMETER_FILE = 1 << 20


def format_bytes(n):
    """`n` bytes in B, kB, MB, GB, TB or PB (powers of 1000)."""
    n = float(n)
    for unit in ("B", "kB", "MB", "GB", "TB"):
        if abs(n) < 1000:
            return f"{n:.3g} {unit}"
        n /= 1000
    return f"{n:.3g} PB"


def available_memory():
    """Memory available to new allocations [bytes], or None if unknown
    (``MemAvailable`` of /proc/meminfo, else the free physical pages)."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def check_allocation(nbytes, what, fraction=0.8):
    """Raise ValueError if `nbytes` exceed `fraction` of the available
    memory; `what` says what would be allocated and which argument sets
    its size."""
    mem = available_memory()
    if mem is not None and nbytes > fraction * mem:
        raise ValueError(f"{what} would need about {format_bytes(nbytes)} "
                         f"of memory, {format_bytes(mem)} is available")


def read_capped(path, what, limit=MAX_PARAMETER_FILE, binary=False):
    """Contents of the regular file `path`, refusing anything else (a
    device, a FIFO, a folder) and files over `limit` bytes, before they are
    read whole."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except OSError as exc:
        raise OSError(exc.errno, f"{what} {path!r} cannot be opened: "
                                 f"{exc.strerror}") from None
    with os.fdopen(fd, "rb") as fh:
        st = os.fstat(fh.fileno())
        if not stat.S_ISREG(st.st_mode):
            raise ValueError(f"{what} {path!r} is not a regular file")
        if st.st_size > limit:
            raise ValueError(f"{what} {path!r} has {st.st_size} bytes; at "
                             f"most {limit} are read")
        data = fh.read(limit + 1)
    if len(data) > limit:
        raise ValueError(f"{what} {path!r} has more than {limit} bytes; at "
                         f"most {limit} are read")
    return data if binary else data.decode("utf-8")


def run_signals(sys):
    """Values a simulated run of `sys` stores per sample (states, inputs
    and outputs), for :func:`time_grid`."""
    return sys.nstates + sys.ninputs + sys.noutputs


def time_grid(horizon, dt, signals, what="horizon", copies=4):
    """The output grid 0, dt, ..., horizon [s], refused before it is
    allocated when it cannot hold.

    Parameters
    ----------
    horizon, dt : float
        Simulated time and output step [s].
    signals : int
        Values stored per sample (:func:`run_signals` of the run's system).
    what : str
        The argument that sets the horizon, for the messages.
    copies : int
        Arrays of that size a run keeps (states, inputs, outputs, the
        response, the CSV table).

    Raises
    ------
    ValueError
        `horizon` not finite, shorter than one step, or too long for the
        available memory (samples × signals × 8 bytes × copies).
    """
    import math
    import numpy as np
    try:
        horizon = float(horizon)
    except (TypeError, ValueError):
        raise TypeError(f"{what} must be a number [s], got {horizon!r}"
                        ) from None
    if not math.isfinite(horizon) or not horizon >= dt:
        raise ValueError(f"{what} must be finite and at least one output "
                         f"step ({dt:g} s), got {horizon!r} s")
    n = int(round(horizon / dt)) + 1
    check_allocation(n * signals * 8 * copies,
                     f"{what} = {horizon:g} s ({n} samples of {signals} "
                     f"signals, every {dt:g} s)")
    return np.arange(n) * dt
