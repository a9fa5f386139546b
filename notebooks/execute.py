"""Execute the notebooks in place, keeping their outputs, and record each
one's runtime in its first cell.

The kernel runs with the inline backend of a reader's Jupyter, so every
figure is stored as an image in the notebook (visible on a repository
page). By default each notebook runs twice: in fast mode
(``IICTRL_FAST=1``, the shortened studies CI runs), only to time it, then
in full mode, whose outputs are stored: what the repository holds.
``--fast`` or ``--full`` runs one mode only and stores its outputs. The
first markdown cell of each notebook gets (or has updated) one line with
the measured wall times, keeping the last measurement of a mode that did
not run::

    *Runtime on a 2-core machine: full 41 s, fast 12 s (measured 2026-12-18).*

Usage::

    python notebooks/execute.py [--fast | --full] [--timeout 900] [NAME ...]

NAME is a notebook's file name or stem (default: every notebook here).
Needs the ``notebooks`` extra (``pip install -e '.[notebooks]'``:
nbclient, nbformat, ipykernel, nbconvert); the test extra has the first
three.
"""

import argparse
import datetime
import os
import pathlib
import re
import sys
import time

HERE = pathlib.Path(__file__).resolve().parent
RUNTIME = re.compile(r"^\*Runtime on a 2-core machine: full (?P<full>.+?), "
                     r"fast (?P<fast>.+?) \(measured (?P<date>[^)]+)\)"
                     r"\.\*$", re.M)


def runtime_line(text, mode, seconds, today):
    """`text` (a markdown cell) with its runtime line for `mode` ('full'
    or 'fast') set to `seconds` [s], the other mode's value kept."""
    values = {"full": "not measured", "fast": "not measured"}
    m = RUNTIME.search(text)
    if m:
        values = {"full": m.group("full"), "fast": m.group("fast")}
    values[mode] = f"{seconds:.0f} s"
    line = (f"*Runtime on a 2-core machine: full {values['full']}, fast "
            f"{values['fast']} (measured {today}).*")
    if m:
        return text[:m.start()] + line + text[m.end():]
    return text.rstrip("\n") + "\n\n" + line


def execute(path, fast, timeout, store=True):
    """Run one notebook in place (its outputs written to the file unless
    `store` is False; the runtime line always); returns its wall time
    [s]."""
    import nbclient
    import nbformat
    nb = nbformat.read(path, as_version=4)
    env = {"IICTRL_FAST": "1" if fast else "0",
           "MPLBACKEND": "module://matplotlib_inline.backend_inline"}
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        t0 = time.perf_counter()
        nbclient.NotebookClient(
            nb, timeout=timeout, kernel_name="python3",
            resources={"metadata": {"path": str(path.parent)}}).execute()
        wall = time.perf_counter() - t0
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    if not store:
        nb = nbformat.read(path, as_version=4)
    first = next(c for c in nb.cells if c.cell_type == "markdown")
    first.source = runtime_line(first.source, "fast" if fast else "full",
                                wall, datetime.date.today().isoformat())
    nbformat.write(nb, path)
    return wall


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*")
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--fast", action="store_true",
                      help="only IICTRL_FAST=1 (the shortened studies), "
                      "stored")
    mode.add_argument("--full", action="store_true",
                      help="only the full studies, stored")
    # > 0 and finite [s per cell], as the iictrl command line's times
    from iictrl.cli import _positive_float
    ap.add_argument("--timeout", type=_positive_float, default=900.0,
                    help="per cell [s] (default 900)")
    args = ap.parse_args(argv)
    paths = sorted(HERE.glob("*.ipynb"))
    if args.names:
        wanted = {pathlib.Path(n).stem for n in args.names}
        paths = [p for p in paths if p.stem in wanted]
        missing = wanted - {p.stem for p in paths}
        if missing:
            ap.error(f"no notebook {sorted(missing)} in {HERE}")
    for p in paths:
        runs = ([(True, True)] if args.fast else [(False, True)] if
                args.full else [(True, False), (False, True)])
        for fast, store in runs:
            wall = execute(p, fast, args.timeout, store)
            print(f"{p.name}: {wall:.0f} s ({'fast' if fast else 'full'}"
                  f"{'' if store else ', timed only'})", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
