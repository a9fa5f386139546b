"""Output files written by replacement, never through a link."""

import contextlib
import os
import tempfile

__all__ = []


def new_file_mode():
    """The mode a new file gets by default: 0666 less the umask."""
    umask = os.umask(0o022)
    os.umask(umask)
    return 0o666 & ~umask


@contextlib.contextmanager
def replacing(path, binary=False, mode=None):
    """Open a temporary file beside `path`; on success rename it to `path`.

    The rename replaces `path` itself: a symlink planted there is replaced,
    and what it points to is left alone; a reader never sees a partial
    file. On an error the temporary file is removed and `path` is as it
    was. The file gets `mode` (default :func:`new_file_mode`).
    """
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=folder,
                               prefix=f".{os.path.basename(path)}.",
                               suffix=".tmp")
    try:
        with os.fdopen(fd, "wb" if binary else "w") as fh:
            yield fh
        os.chmod(tmp, new_file_mode() if mode is None else mode)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def save_figure(fig, path, **kwargs):
    """`fig.savefig` into `path` by replacement (the format from its
    suffix)."""
    fmt = os.path.splitext(path)[1].lstrip(".") or "png"
    with replacing(path, binary=True) as fh:
        fig.savefig(fh, format=fmt, **kwargs)


def output_folder(path, option="out"):
    """Check (before anything runs) that `path` can be an output folder;
    created later by :func:`make_folder`."""
    if path is None:
        return
    if os.path.lexists(path) and not os.path.isdir(path):
        what = ("a symlink that leads to no folder (broken or looping)"
                if os.path.islink(path) else "not a folder")
        raise ValueError(f"{option} {path!r} exists and is {what}")
    if os.path.isdir(path):
        # an existing folder must take a file now, not after the run
        try:
            tempfile.TemporaryFile(dir=path).close()
        except OSError as exc:
            raise OSError(exc.errno, f"{option} {path!r} cannot be written "
                                     f"({exc.strerror})") from None


def make_folder(path, option="out"):
    """Create the output folder `path` (and its parents)."""
    output_folder(path, option)
    try:
        os.makedirs(path, exist_ok=True)
    except OSError as exc:
        raise OSError(exc.errno, f"{option} {path!r} cannot be created: "
                                 f"{exc.strerror}") from None
