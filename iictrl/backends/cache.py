"""One private, verified cache folder for everything numba or iictrl
loads from disk.

The numba backend keeps compiled code on disk so that later processes skip
the compilation: numba's pickled index and data files of iictrl's fixed
kernels (:mod:`iictrl.backends.kernels`, :mod:`iictrl.backends.integrators`)
and of every generated module (:mod:`iictrl.backends.fused`), the generated
sources themselves and the ahead-of-time extension modules
(:mod:`iictrl.backends.aot`). All of it is code: a file another user could
have written must never be unpickled or imported. The rules:

* **One folder.** ``IICTRL_CACHE_DIR`` if set, else ``~/.cache/iictrl``.
  iictrl's functions never use numba's own locations (the package's
  ``__pycache__``, ``NUMBA_CACHE_DIR``, ``~/.cache/numba``): their numba
  cache lives in ``<folder>/numba/``, whatever ``NUMBA_CACHE_DIR`` says
  (a cache locator of iictrl's, :func:`njit`, :func:`cfunc`).
* **Checked as a whole, before anything is opened** (:func:`check_private`,
  the rule of sshd's ``StrictModes``): the folder is a real folder (not a
  symlink) owned by the current user; it and every folder above it are
  owned by the user or by root and not writable by group or others --
  except a folder with the sticky bit (``/tmp``), in which no other user
  can rename or remove what the user owns, and the folders below one of
  the user's that nobody else may enter (a home of mode 0700); every
  entry below it is owned by the user and not writable by group or
  others. Since no folder on the path can be written by another user, no
  path can be swapped while the process runs.
* **Checked again at every load.** Each index or data file is opened
  without following links and used only if, on the open descriptor, it is
  a regular file of the user with one link and no group or other write
  bit; otherwise it is not read (:class:`CacheWarning`) and the function
  is compiled in memory.
* **Written private.** Folders are created 0700 and files 0600 whatever
  the umask (a temporary file, then a rename).
* **When the check fails**, :class:`CacheWarning` says why and the run goes
  on uncached: everything is compiled in memory and nothing is read from
  disk. When the default folder cannot be created (a read-only home), a
  private ``tempfile.mkdtemp`` folder serves this process and is removed
  at exit; when a folder's cache files cannot be written, the compiled
  code stays in memory (one :class:`CacheWarning`).

Another process of the same user is outside this model: it can change
the user's own files anyway.
"""

import atexit
import contextlib
import functools
import hashlib
import inspect
import os
import pickle
import shutil
import stat
import sys
import tempfile
import uuid
import warnings

from .._files import replacing

__all__ = ["CacheWarning", "cache_dir", "check_private", "write_private",
           "njit", "cfunc"]

_PRIVATE_TMP = []          # the mkdtemp folder of this process, if any
_WRITE_WARNED = set()      # folders whose failed writes were reported


class CacheWarning(UserWarning):
    """The cache folder is not private, or a cache file is refused or
    cannot be written; the run goes on without it."""


def _make_private(path):
    """Create `path` and any missing parents with mode 0700."""
    missing = []
    p = os.path.abspath(path)
    while not os.path.lexists(p):
        missing.append(p)
        parent = os.path.dirname(p)
        if parent == p:
            break
        p = parent
    for d in reversed(missing):
        try:
            os.mkdir(d, 0o700)
        except FileExistsError:
            continue
        os.chmod(d, 0o700)         # the umask may have removed bits only


def _writable_by_others(st):
    return st.st_mode & (stat.S_IWGRP | stat.S_IWOTH)


def check_ancestors(path, uid=None):
    """Why a folder above `path` lets another user swap it, or None.

    The folders from ``/`` down to the parent of `path` (links resolved)
    must each be owned by `uid` (default the current user) or root and
    not be writable by group or others unless they have the sticky bit;
    below a folder of `uid` that group and others cannot enter (no
    search bit: a home of mode 0700) no other user can reach anything, and
    the folders further down are not checked.

    Returns
    -------
    str or None
        The reason, naming the folder.
    """
    uid = os.getuid() if uid is None else uid
    p = os.path.realpath(os.path.dirname(os.path.abspath(path)))
    chain = [p]
    while os.path.dirname(chain[-1]) != chain[-1]:
        chain.append(os.path.dirname(chain[-1]))
    for p in reversed(chain):                  # from / down
        try:
            st = os.lstat(p)
        except OSError as exc:
            return f"{p!r} cannot be read ({exc.strerror})"
        if st.st_uid not in (uid, 0):
            return (f"{p!r}, a folder above the cache, is owned by uid "
                    f"{st.st_uid}, not by {uid} or root")
        if st.st_uid == uid and not st.st_mode & (stat.S_IXGRP
                                                  | stat.S_IXOTH):
            return None                        # closed to everyone else
        if _writable_by_others(st) and not st.st_mode & stat.S_ISVTX:
            return (f"{p!r}, a folder above the cache, is writable by "
                    f"group or others without the sticky bit (mode "
                    f"{stat.S_IMODE(st.st_mode):o})")
    return None


def check_private(path, uid=None):
    """Why `path` is not a private cache folder, or None if it is.

    Private: a real folder (not a symlink) owned by `uid` (default the
    current user), not writable by group or others, every folder above it
    as :func:`check_ancestors` requires, and every entry below it owned by
    `uid` and not writable by group or others.

    Returns
    -------
    str or None
        The reason, naming the offending path.
    """
    uid = os.getuid() if uid is None else uid

    def bad(p, st):
        if st.st_uid != uid:
            return f"{p!r} is owned by uid {st.st_uid}, not by {uid}"
        if _writable_by_others(st):
            return (f"{p!r} is writable by group or others (mode "
                    f"{stat.S_IMODE(st.st_mode):o})")
        return None

    why = check_ancestors(path, uid)
    if why:
        return why
    try:
        st = os.lstat(path)
    except OSError as exc:
        return f"{path!r} cannot be read ({exc.strerror})"
    if not stat.S_ISDIR(st.st_mode):
        return f"{path!r} is not a folder"
    why = bad(path, st)
    if why:
        return why
    for root, dirs, files in os.walk(path):
        for name in dirs + files:
            p = os.path.join(root, name)
            try:
                st = os.lstat(p)
            except OSError:
                continue               # removed meanwhile: nothing to load
            why = bad(p, st)
            if why:
                return why
    return None


def _mkdtemp():
    if not _PRIVATE_TMP:
        path = os.path.realpath(tempfile.mkdtemp(prefix="iictrl-cache-"))
        _PRIVATE_TMP.append(path)
        atexit.register(shutil.rmtree, path, True)
    return _PRIVATE_TMP[0]


def cache_dir():
    """The cache folder to use (links above it resolved), or None to run
    uncached.

    ``IICTRL_CACHE_DIR`` if set, else ``~/.cache/iictrl``; created 0700.
    A folder that fails :func:`check_private` gives a
    :class:`CacheWarning` and None. When the default folder cannot be
    created, a private temporary folder of this process is used (removed
    at exit); when ``IICTRL_CACHE_DIR`` cannot be created, the run is
    uncached, with a warning.
    """
    env = os.environ.get("IICTRL_CACHE_DIR")
    path = env or os.path.join(os.path.expanduser("~"), ".cache", "iictrl")
    try:
        _make_private(path)
    except OSError as exc:
        if env:
            warnings.warn(f"IICTRL_CACHE_DIR {path!r} cannot be created "
                          f"({exc.strerror}); running uncached (compiled "
                          f"in memory, nothing loaded from disk)",
                          CacheWarning, stacklevel=3)
            return None
        path = _mkdtemp()
    path = os.path.join(os.path.realpath(os.path.dirname(
        os.path.abspath(path))), os.path.basename(os.path.abspath(path)))
    why = check_private(path)
    if why is not None:
        warnings.warn(f"the iictrl cache is not private: {why}; running "
                      f"uncached (compiled in memory, nothing loaded from "
                      f"disk). Fix the owner and mode (chmod 700 for "
                      f"folders, 600 for files) or set IICTRL_CACHE_DIR "
                      f"to a private folder", CacheWarning, stacklevel=3)
        return None
    return path


def write_private(path, text):
    """Write `text` to `path` atomically, mode 0600 (a temporary file in
    the same folder, then a rename that replaces `path` itself, not what a
    symlink there points to)."""
    with replacing(path, mode=0o600) as fh:
        fh.write(text)


def file_problem(st):
    """Why a file (its ``stat`` result, not following links) must not be
    loaded from the cache, or None: it must be a regular file of this
    user with one link and no group or other write bit."""
    if not stat.S_ISREG(st.st_mode):
        return "not a regular file"
    if st.st_uid != os.getuid():
        return f"owned by uid {st.st_uid}, not by {os.getuid()}"
    if _writable_by_others(st):
        return (f"writable by group or others (mode "
                f"{stat.S_IMODE(st.st_mode):o})")
    if st.st_nlink != 1:
        return f"a file with {st.st_nlink} links"
    return None


def open_trusted(path):
    """`path` opened for reading in binary mode if it is a regular file of
    this user with one link and no group or other write bit (checked on
    the open descriptor, links not followed); None if it does not exist.

    Raises
    ------
    PermissionError
        Naming the file and why it is refused.
    """
    flags = os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | \
        getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags)
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise PermissionError(f"{path!r} cannot be opened ({exc.strerror};"
                              f" a symlink is refused)") from None
    why = file_problem(os.fstat(fd))
    if why:
        os.close(fd)
        raise PermissionError(f"{path!r} is {why}")
    return os.fdopen(fd, "rb")


# -- numba's cache, in the private folder -------------------------------------
def _warn_write(folder, exc):
    if folder not in _WRITE_WARNED:
        _WRITE_WARNED.add(folder)
        warnings.warn(f"the numba cache in {folder!r} cannot be written "
                      f"({exc}); the compiled code stays in memory",
                      CacheWarning, stacklevel=4)


@functools.lru_cache(maxsize=None)
def _classes():
    """numba's cache classes with iictrl's locator and file checks (built
    at first use: numba is optional)."""
    from numba.core import caching

    class Locator(caching._CacheLocator):
        """``<root>/numba/<folder of the source>_<hash>``, created 0700."""

        def __init__(self, py_func, py_file, root):
            self._py_file = py_file
            self._lineno = py_func.__code__.co_firstlineno
            self._path = os.path.join(
                root, "numba", self.get_suitable_cache_subpath(py_file))

        def ensure_cache_path(self):
            _make_private(self._path)

        def get_cache_path(self):
            return self._path

        def get_source_stamp(self):
            # a digest of the source file's content
            try:
                with open(self._py_file, "rb") as fh:
                    return hashlib.sha256(fh.read()).hexdigest()
            except OSError:
                return None

        def get_disambiguator(self):
            return str(self._lineno)

    class Impl(caching.CompileResultCacheImpl):
        # the locator is fixed: NUMBA_CACHE_DIR and
        # NUMBA_CACHE_LOCATOR_CLASSES are not consulted
        def __init__(self, py_func, root):
            self._lineno = py_func.__code__.co_firstlineno
            qualname = getattr(py_func, "__qualname__", py_func.__name__)
            source = inspect.getfile(py_func)
            self._locator = Locator(py_func, source, root)
            modname = os.path.splitext(os.path.basename(source))[0]
            self._filename_base = self.get_filename_base(
                f"{modname}.{qualname}", getattr(sys, "abiflags", ""))

    class File(caching.IndexDataCacheFile):
        """Index and data files read only when :func:`open_trusted`
        accepts them, written 0600."""

        def _read(self, path):
            try:
                fh = open_trusted(path)
            except PermissionError as exc:
                warnings.warn(f"numba cache file refused: {exc}; not "
                              f"loaded (compiled in memory)", CacheWarning,
                              stacklevel=6)
                return None
            if fh is None:
                return None
            with fh:
                return fh.read()

        def _load_index(self):
            data = self._read(self._index_path)
            if data is None:
                return {}
            try:
                version, rest = _split_version(data)
                if version != self._version:
                    return {}
                stamp, overloads = pickle.loads(rest)
            except Exception:          # a truncated or foreign index
                return {}
            return overloads if stamp == self._source_stamp else {}

        def _load_data(self, name):
            data = self._read(self._data_path(name))
            if data is None:
                raise OSError(f"{name}: not loaded")   # numba: a miss
            return pickle.loads(data)

        @contextlib.contextmanager
        def _open_for_write(self, filepath):
            tmp = f"{filepath}.tmp.{uuid.uuid4().hex[:16]}"
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL
                         | getattr(os, "O_NOFOLLOW", 0)
                         | getattr(os, "O_CLOEXEC", 0), 0o600)
            try:
                os.fchmod(fd, 0o600)
                with os.fdopen(fd, "wb") as fh:
                    yield fh
                os.replace(tmp, filepath)
            except BaseException:
                with contextlib.suppress(OSError):
                    os.unlink(tmp)
                raise

    class FunctionCache(caching.FunctionCache):
        def __init__(self, py_func, root):
            self._name = repr(py_func)
            self._py_func = py_func
            self._impl = Impl(py_func, root)
            self._cache_path = self._impl.locator.get_cache_path()
            self._cache_file = File(
                cache_path=self._cache_path,
                filename_base=self._impl.filename_base,
                source_stamp=self._impl.locator.get_source_stamp())
            self.enable()

        def save_overload(self, sig, data):
            try:
                super().save_overload(sig, data)
            except OSError as exc:
                _warn_write(self._cache_path, exc)

    return FunctionCache


def _split_version(data):
    """numba's index: a pickled version string, then the pickled rest."""
    import io
    buf = io.BytesIO(data)
    version = pickle.load(buf)
    return version, buf.read()


def numba_cache_path(py_file, root):
    """The folder of numba's files of functions in `py_file` under the
    cache folder `root`."""
    from numba.core import caching
    return os.path.join(
        root, "numba",
        caching._CacheLocator.get_suitable_cache_subpath(py_file))


def _attach(obj, root):
    """Give a numba dispatcher (or cfunc) iictrl's private cache in `root`
    (nothing when `root` is None: compiled in memory)."""
    if root is not None:
        obj._cache = _classes()(getattr(obj, "py_func", None)
                                or obj._pyfunc, root)
    return obj


def njit(root, **options):
    """``numba.njit(**options)`` cached in the private folder `root` (a
    :func:`cache_dir`; None: not cached), never in numba's own
    locations."""
    import numba

    def decorate(fun):
        return _attach(numba.njit(**options)(fun), root)
    return decorate


def cfunc(root, sig, **options):
    """``numba.cfunc(sig, **options)`` cached like :func:`njit`."""
    import numba

    def decorate(fun):
        return _attach(numba.cfunc(sig, **options)(fun), root)
    return decorate
