"""Size limits checked before anything large is read or allocated."""

import os
import stat

__all__ = []

#: Largest parameter file read [bytes] (the full AHV table is about 3 kB).
MAX_PARAMETER_FILE = 1 << 20

#: Most integration steps one case may take over a run (RK4 steps of a
#: fixed-step run, or the T span over ``max_step`` of an adaptive one):
#: 1e9 steps of the AHV loop's 0.9 µs right-hand side take about an hour
#: a case; a step count beyond it is a mistyped step, refused with its
#: reason rather than run for days or rounded.
MAX_STEPS = 10 ** 9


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
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode):
        os.close(fd)
        kind = "a folder, " if stat.S_ISDIR(st.st_mode) else ""
        raise ValueError(f"{what} {path!r} is {kind}not a regular file")
    with os.fdopen(fd, "rb") as fh:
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
    import numpy as np
    return np.arange(grid_size(horizon, dt, signals, what, copies)) * dt


def grid_size(horizon, dt, signals, what="horizon", copies=4):
    """Samples of the grid :func:`time_grid` makes, checked the same way
    without allocating anything (arguments and errors as there)."""
    import math
    try:
        horizon = float(horizon)
    except (TypeError, ValueError):
        raise TypeError(f"{what} must be a number [s], got {horizon!r}"
                        ) from None
    if not math.isfinite(horizon) or not horizon >= dt:
        raise ValueError(f"{what} must be finite and at least one output "
                         f"step ({dt:g} s), got {horizon!r} s")
    n = int(round(horizon / dt)) + 1
    check_allocation(float(n) * signals * 8 * copies,
                     f"{what} = {horizon:g} s ({n} samples of {signals} "
                     f"signals, every {dt:g} s)")
    return n


def rk4_steps(T, dt, what="dt"):
    """RK4 steps of each output interval of `T`: ceil((T_k+1 − T_k)/dt)
    (one per interval when `dt` is None), refused before anything is
    allocated when a case would take more than :data:`MAX_STEPS` in all.

    Parameters
    ----------
    T : ndarray
        Output times [s], strictly increasing.
    dt : float or None
        The step [s], > 0 and finite (checked by the caller).
    what : str
        The argument that sets the step, for the message.

    Returns
    -------
    ndarray of int64
        Steps per interval, each >= 1.

    Raises
    ------
    ValueError
        The step count is not finite or exceeds :data:`MAX_STEPS` (a step
        of 1e-22 s is refused, never rounded to one step per interval).
    """
    import numpy as np
    spans = np.diff(T)
    if dt is None:
        return np.ones(len(spans), np.int64)
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
        ratio = spans / float(dt)
        total = float(np.sum(np.ceil(ratio - 1e-9)))
    if not total <= MAX_STEPS:          # inf, NaN or too many
        raise ValueError(
            f"{what} = {dt:g} s gives {total:.3g} RK4 steps per case over "
            f"T ({T[-1] - T[0]:g} s, {len(spans)} intervals); at most "
            f"{MAX_STEPS:.0e} are run: use a larger {what} or a shorter "
            f"run")
    return np.maximum(1, np.ceil(ratio - 1e-9)).astype(np.int64)


def adaptive_steps(T, max_step, what="max_step"):
    """Refuse a `max_step` [s] that forces more than :data:`MAX_STEPS`
    steps over `T` (an adaptive solver would run for days)."""
    import math
    if math.isinf(max_step):
        return
    if not (max_step > 0):
        raise ValueError(f"{what} must be > 0 [s], got {max_step!r}")
    steps = (T[-1] - T[0]) / max_step
    if not steps <= MAX_STEPS:
        raise ValueError(
            f"{what} = {max_step:g} s forces at least {steps:.3g} steps over "
            f"T ({T[-1] - T[0]:g} s); at most {MAX_STEPS:.0e} are run: use "
            f"a larger {what}")


def check_batch_memory(N, nt, signals, what="simulate_batch"):
    """Refuse N cases × `nt` samples × `signals` recorded values (8 bytes
    each) that cannot fit, before they are allocated."""
    check_allocation(float(N) * nt * signals * 8,
                     f"{what}: {N} case(s) x {nt} samples x {signals} "
                     f"recorded signals (set outputs=, record_states=False"
                     f" or fewer samples of T)")
