"""The SQLite store of a Monte Carlo campaign: one writer, exact schema.

A store holds two tables, ``meta`` (the campaign's identity) and
``cases`` (one row per finished case), and nothing else. Rules, so that
long campaigns on shared machines neither lose nor fake results:

* one writer: a writer holds an exclusive advisory lock on
  ``<store>.lock`` (with its pid in it) for the store's whole life; a
  second writer is refused at once with :class:`StoreLockedError`, which
  names the holder. Creating a store happens under the lock, in a
  temporary file renamed into place, so concurrent creators cannot race;
* an existing file is validated read-only first and must have exactly
  the store's schema (no views, triggers, indexes or other tables): a
  refused file is never written to;
* a writer checks that it can write before any case is computed;
* every SQLite failure becomes a :class:`StoreError` (a ``ValueError``)
  naming the file and the cause: read-only, disk full, locked, not a
  store;
* readers take no lock, and a finished store on a read-only medium can
  still be read (``mode='r'``);
* every value read is checked: JSON nested at most :data:`MAX_JSON_DEPTH`
  deep, and, with :class:`RowRules`, every row (case id in range, a known
  status, the metrics that status records as numbers or null, the draw
  as a flat object of the expected names); a failure is one
  :class:`StoreError` naming the store and the row;
* the lock file is used only if it is a regular file of the user with
  one link (a hard link to another file, a FIFO or a device is refused,
  never written to).
"""

import json
import math
import os
import re
import sqlite3
import stat
import tempfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

from ._files import new_file_mode

__all__ = ["CampaignStore", "StoreError", "StoreLockedError", "RowRules",
           "CASE_COLUMNS", "STORE_VERSION", "MAX_JSON_DEPTH"]

STORE_VERSION = 1
#: Columns of the ``cases`` table, in order.
CASE_COLUMNS = ("case_id", "draw", "status", "reason", "metrics", "elapsed")
_DDL = ("CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)",
        "CREATE TABLE cases (case_id INTEGER PRIMARY KEY, draw TEXT NOT "
        "NULL, status TEXT NOT NULL, reason TEXT NOT NULL, metrics TEXT NOT "
        "NULL, elapsed REAL NOT NULL)")


#: Deepest nesting of a JSON value read from a store (a store's own values
#: nest at most 2 deep; Python's parser overflows its stack near 1000).
MAX_JSON_DEPTH = 16

_STRINGS = re.compile(r'"(?:[^"\\]|\\.)*"')


class StoreError(ValueError):
    """A campaign store cannot be used; the message names file and cause."""


def _json_depth(text):
    """Deepest bracket nesting of JSON `text` (strings left out)."""
    depth = deepest = 0
    for ch in re.findall(r"[\[\]{}]", _STRINGS.sub("", text)):
        depth += 1 if ch in "[{" else -1
        deepest = max(deepest, depth)
    return deepest


def load_json(text, where):
    """`text` parsed as JSON, at most :data:`MAX_JSON_DEPTH` deep; else
    :class:`StoreError` naming `where` (the store and the row or key)."""
    if not isinstance(text, str):
        raise StoreError(f"{where} is not JSON text (an SQLite "
                         f"{type(text).__name__})")
    if _json_depth(text) > MAX_JSON_DEPTH:
        raise StoreError(f"{where} is nested more than {MAX_JSON_DEPTH} "
                         f"deep")
    try:
        return json.loads(text)
    except (ValueError, RecursionError) as exc:
        raise StoreError(f"{where} is not valid JSON ({exc})") from None


@dataclass(frozen=True)
class RowRules:
    """What each stored case must hold; :class:`CampaignStore` checks
    every row against it when the store is opened and when rows are read.

    Parameters
    ----------
    n : int
        Case ids are 0 .. n-1.
    metrics : mapping of str to sequence of str
        The statuses a case may have, each with the metric names a case
        of that status records (more are allowed). A metric is a finite
        number, NaN (what iictrl writes for a metric a run does not
        have), null, or a flat object of such values; never infinite.
    draw_keys : sequence of str, optional
        The names of a draw (a flat object of finite numbers); None
        accepts any flat object of finite numbers.
    """

    n: int
    metrics: Mapping[str, Sequence[str]]
    draw_keys: Sequence[str] | None = None

    def check(self, row):
        """Why `row` (case, draw, status, reason, metrics, elapsed as
        read, JSON parsed) breaks the rules, or None."""
        case, draw, status, reason, metrics, elapsed = row
        if not isinstance(case, int) or not 0 <= case < self.n:
            return f"case id {case!r} is not in [0, {self.n})"
        if status not in self.metrics:
            return (f"status {status!r} is not one of "
                    f"{sorted(self.metrics)}")
        if not isinstance(reason, str):
            return f"reason is not text ({reason!r})"
        if not _is_number(elapsed, finite=True) or elapsed < 0:
            return f"elapsed {elapsed!r} is not a time >= 0 [s]"
        if not isinstance(draw, dict) or not all(
                _is_number(v, finite=True) for v in draw.values()):
            return "draw is not an object of finite numbers"
        if self.draw_keys is not None and set(draw) != set(self.draw_keys):
            return (f"draw has the names {sorted(draw)}, expected "
                    f"{sorted(self.draw_keys)}")
        if not isinstance(metrics, dict):
            return "metrics is not an object"
        missing = [k for k in self.metrics[status] if k not in metrics]
        if missing:
            return f"a case of status {status!r} lacks the metrics {missing}"
        for k, v in metrics.items():
            vals = v.values() if isinstance(v, dict) else [v]
            if not all(x is None or _is_number(x) for x in vals):
                return (f"metric {k!r} is {v!r}, not a number, null or an "
                        f"object of them")
        return None


def _is_number(x, finite=False):
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return False
    return math.isfinite(x) or (not finite and math.isnan(x))


class StoreLockedError(StoreError):
    """Another process is writing to the store.

    Attributes
    ----------
    pid : int or None
        Process id of the writer holding the lock, if it could be read.
    """

    def __init__(self, message, pid=None):
        super().__init__(message)
        self.pid = pid


def _schema():
    """sqlite_master rows of a store, as SQLite records our DDL."""
    con = sqlite3.connect(":memory:")
    try:
        for stmt in _DDL:
            con.execute(stmt)
        return _master(con)
    finally:
        con.close()


def _master(con):
    return sorted(tuple(r) for r in con.execute(
        "SELECT type, name, tbl_name, COALESCE(sql, '') FROM sqlite_master"))


def _cause(exc):
    """Plain-words cause of an SQLite error."""
    text = str(exc)
    low = text.lower()
    if "disk is full" in low or "disk full" in low:
        return f"the disk is full ({text})"
    if "readonly" in low or "read-only" in low:
        return f"it is read-only ({text})"
    if "locked" in low or "busy" in low:
        return f"it is locked by another connection ({text})"
    if "not a database" in low or "malformed" in low:
        return f"not an iictrl campaign store ({text})"
    return text


class _Lock:
    """Exclusive advisory lock on ``<store>.lock``, holding our pid."""

    def __init__(self, store):
        self.path = store + ".lock"
        self.fd = None
        while True:
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT
                             | getattr(os, "O_NOFOLLOW", 0)
                             | getattr(os, "O_NONBLOCK", 0), 0o644)
            except OSError as exc:
                raise StoreError(f"store {store!r}: cannot create its lock "
                                 f"file {self.path!r} ({exc.strerror}); is "
                                 f"the folder writable?") from None
            st = os.fstat(fd)
            if st.st_nlink == 0:        # its holder removed it: again
                os.close(fd)
                continue
            why = _lock_file_problem(st)
            if why:
                os.close(fd)
                raise StoreError(f"store {store!r}: its lock file "
                                 f"{self.path!r} is {why}; it is not used "
                                 f"(remove it if it is not another file's "
                                 f"link)")
            if not _try_lock(fd):
                pid = _read_pid(fd)
                os.close(fd)
                who = f"pid {pid}" if pid else "another process"
                raise StoreLockedError(
                    f"store {store!r} is in use by another iictrl run "
                    f"({who}, lock {self.path!r}); wait for it to finish "
                    f"or use another file", pid=pid)
            # the holder before us may have removed the file meanwhile: the
            # lock is ours only if the path still names the locked file
            try:
                same = os.path.samestat(os.fstat(fd), os.stat(self.path))
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self.fd = fd

    def release(self):
        if self.fd is None:
            return
        try:
            os.unlink(self.path)        # while locked: no one else has it
        except OSError:
            pass
        os.close(self.fd)               # closing drops the lock
        self.fd = None


def _lock_file_problem(st):
    """Why the opened lock file `st` (its fstat) must not be used, or
    None: it must be a regular file of this user with one link."""
    if not stat.S_ISREG(st.st_mode):
        return "not a regular file"
    if hasattr(os, "getuid") and st.st_uid != os.getuid():
        return f"owned by uid {st.st_uid}, not by {os.getuid()}"
    if st.st_nlink != 1:
        return (f"a file with {st.st_nlink} links (a hard link to another "
                f"file would be overwritten)")
    return None


def _try_lock(fd):
    try:
        import fcntl
    except ImportError:                 # Windows
        import msvcrt
        try:
            msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)
            return True
        except OSError:
            return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return True
    except BlockingIOError:
        return False


def _read_pid(fd):
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        return int(os.read(fd, 32).decode().strip() or 0) or None
    except (OSError, ValueError):
        return None


def _open_ro(path, immutable=False):
    """Read-only connection; an immutable one when asked or when neither
    the file nor its folder can be written (a read-only medium, where
    SQLite could not create the WAL index)."""
    uri = f"file:{_quote(path)}?mode=ro"
    folder = os.path.dirname(os.path.abspath(path))
    if immutable or not (os.access(path, os.W_OK)
                         and os.access(folder, os.W_OK)):
        uri += "&immutable=1"
    return sqlite3.connect(uri, uri=True, timeout=30)


def _quote(path):
    from urllib.parse import quote
    return quote(os.path.abspath(path))


class CampaignStore:
    """SQLite store of a campaign's cases (one row per case; module doc).

    Parameters
    ----------
    path : str
        File. With ``mode='w'`` it is created if missing.
    meta : dict, optional
        Scenario, n, seed, spread, horizon, dt (and law). An existing
        store must have been made with the same values (else
        :class:`StoreError`). Required to create a store; with ``mode='r'``
        None reads whatever campaign the store holds.
    mode : {'w', 'r'}
        'w' (default): the one writer, holding the store's lock until
        :meth:`close`. 'r': read only, no lock (works on a read-only
        medium).
    rules : RowRules or callable, optional
        What every row must hold (or a function of the store's meta
        returning them); every stored row is checked when the store is
        opened, and :meth:`rows` checks what it returns. None: rows are
        only parsed (JSON, bounded nesting).

    Raises
    ------
    StoreLockedError
        ``mode='w'`` and another process writes to the store.
    StoreError
        The file is not a store, belongs to another campaign, or cannot be
        read or (``mode='w'``) written; the message names the cause.
    """

    def __init__(self, path, meta=None, mode="w",
                 rules: RowRules | Callable | None = None):
        if mode not in ("w", "r"):
            raise ValueError(f"mode must be 'w' or 'r', got {mode!r}")
        if not isinstance(path, (str, os.PathLike)):
            raise TypeError(f"path must be a file path, got {path!r}")
        path = os.fspath(path)
        if not path:
            raise ValueError("path must not be empty")
        self.path, self.mode = path, mode
        self.con, self._lock = None, None
        exists = os.path.exists(path)
        if os.path.isdir(path):
            raise StoreError(f"store {path!r} is a folder, not a file")
        if exists and not os.path.isfile(path):
            raise StoreError(f"store {path!r} is not a regular file")
        if mode == "r" or meta is None:
            if not exists:
                raise StoreError(f"store {path!r} does not exist")
        folder = os.path.dirname(os.path.abspath(path))
        if not os.path.isdir(folder):
            raise StoreError(f"store {path!r}: its folder {folder!r} does "
                             f"not exist")
        try:
            if mode == "w":
                self._lock = _Lock(path)
                exists = os.path.exists(path) and os.path.getsize(path) > 0
            stored = self._validate(path) if exists else None
            if meta is None:
                meta = {k: v for k, v in stored.items() if k != "version"}
            self.meta = {k: meta[k] for k in sorted(meta)}
            want = {k: json.dumps(v) for k, v in self.meta.items()}
            want["version"] = json.dumps(STORE_VERSION)
            if stored is not None:
                have = {k: json.dumps(v) for k, v in stored.items()}
                if have != want:
                    diff = sorted(k for k in set(have) | set(want)
                                  if have.get(k) != want.get(k))
                    raise StoreError(f"store {path!r} belongs to another "
                                     f"campaign (differs in {diff}); use "
                                     f"another file")
            if mode == "r":
                self.con = _open_ro(path)
            elif stored is None:
                self._create(path, want)
                self.con = self._connect_rw(path)
            else:
                self.con = self._connect_rw(path)
            try:
                self.rules = rules(self.meta) if callable(rules) else rules
            except (KeyError, TypeError, ValueError) as exc:
                raise StoreError(f"store {path!r}: its meta does not "
                                 f"describe a campaign ({type(exc).__name__}"
                                 f": {exc})") from None
            if stored is not None and self.rules is not None:
                self.rows()                 # every row, before any use
        except BaseException:
            self.close()
            raise

    # -- opening --------------------------------------------------------------
    @staticmethod
    def _validate(path):
        """Stored meta of an existing file, read without writing to it."""
        try:
            # immutable when no writer keeps a WAL: a refused file gets
            # no -wal and -shm files beside it
            con = _open_ro(path, immutable=not os.path.exists(path + "-wal"))
        except sqlite3.Error as exc:
            raise StoreError(f"store {path!r} cannot be opened: "
                             f"{_cause(exc)}") from None
        try:
            try:
                master = _master(con)
            except sqlite3.Error as exc:
                raise StoreError(f"store {path!r}: {_cause(exc)}") from None
            if master != _schema():
                names = sorted(f"{t} {n}" for t, n, _, _ in master)
                raise StoreError(f"store {path!r} is not an iictrl campaign "
                                 f"store (it holds {names}; a store holds "
                                 f"exactly the tables meta and cases); use "
                                 f"another file")
            try:
                rows = list(con.execute("SELECT key, value FROM meta"))
            except sqlite3.Error as exc:
                raise StoreError(f"store {path!r}: its meta table cannot be "
                                 f"read ({exc})") from None
            stored = {k: load_json(v, f"store {path!r}: meta {k!r}")
                      for k, v in rows}
        finally:
            con.close()
        if stored.get("version") != STORE_VERSION:
            raise StoreError(f"store {path!r}: store version "
                             f"{stored.get('version')!r}, this iictrl reads "
                             f"version {STORE_VERSION}")
        return stored

    @staticmethod
    def _create(path, want):
        folder = os.path.dirname(os.path.abspath(path))
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".iictrl-store-",
                                   suffix=".tmp")
        os.close(fd)
        try:
            con = sqlite3.connect(tmp)
            try:
                con.execute("PRAGMA journal_mode=WAL")
                with con:
                    for stmt in _DDL:
                        con.execute(stmt)
                    con.executemany("INSERT INTO meta VALUES (?, ?)",
                                    sorted(want.items()))
            finally:
                con.close()
            # the usual mode of a new file (mkstemp makes it 0600)
            os.chmod(tmp, new_file_mode())
            os.replace(tmp, path)
        except sqlite3.Error as exc:
            raise StoreError(f"store {path!r} cannot be created: "
                             f"{_cause(exc)}") from None
        except OSError as exc:
            raise StoreError(f"store {path!r} cannot be created: "
                             f"{exc.strerror}") from None
        finally:
            for p in (tmp, tmp + "-wal", tmp + "-shm"):
                try:
                    os.unlink(p)
                except OSError:
                    pass

    @staticmethod
    def _connect_rw(path):
        folder = os.path.dirname(os.path.abspath(path))
        if not os.access(path, os.W_OK) or not os.access(folder, os.W_OK):
            raise StoreError(f"store {path!r} is read-only (the file or its "
                             f"folder cannot be written); read it with "
                             f"mode='r' (the CLI does so when nothing is "
                             f"left to run) or copy it somewhere writable")
        try:
            con = sqlite3.connect(f"file:{_quote(path)}?mode=rw", uri=True,
                                  timeout=30)
            con.execute("PRAGMA journal_mode=WAL")
            # prove that writing works before any case is computed
            con.execute("BEGIN IMMEDIATE")
            con.execute("ROLLBACK")
        except sqlite3.Error as exc:
            raise StoreError(f"store {path!r} cannot be written: "
                             f"{_cause(exc)}") from None
        return con

    # -- reading and writing --------------------------------------------------
    def _query(self, sql, *args):
        try:
            return list(self.con.execute(sql, *args))
        except sqlite3.Error as exc:
            raise StoreError(f"store {self.path!r}: {_cause(exc)}") from None

    def done(self):
        """Case ids already stored."""
        return {r[0] for r in self._query("SELECT case_id FROM cases")}

    def failed(self):
        """Case ids recorded as ``failed`` (worker error or timeout)."""
        return {r[0] for r in self._query(
            "SELECT case_id FROM cases WHERE status = 'failed'")}

    def write(self, rows):
        """Store finished cases in one transaction (all or none); a case
        already stored as ``failed`` is replaced (a resumed retry).

        Raises
        ------
        StoreError
            The write failed (disk full, read-only, ...): no row of `rows`
            is stored, every earlier chunk is.
        """
        if self.mode != "w":
            raise StoreError(f"store {self.path!r} was opened read-only")
        try:
            with self.con:
                self.con.executemany(
                    "INSERT OR REPLACE INTO cases VALUES (?, ?, ?, ?, ?, ?)",
                    [(r["case"], json.dumps(r["draw"]), r["status"],
                      r["reason"], json.dumps(r["metrics"]),
                      r["elapsed"]) for r in rows])
        except sqlite3.Error as exc:
            raise StoreError(f"store {self.path!r}: writing {len(rows)} "
                             f"case(s) failed: {_cause(exc)}") from None

    def rows(self):
        """Every stored case as a dict, by case id."""
        out = []
        for cid, draw, status, reason, metrics, el in self._query(
                "SELECT * FROM cases ORDER BY case_id"):
            where = f"store {self.path!r}, case row {cid!r}:"
            row = (cid, load_json(draw, f"{where} draw"), status, reason,
                   load_json(metrics, f"{where} metrics"), el)
            why = None if self.rules is None else self.rules.check(row)
            if why:
                raise StoreError(f"{where} {why}; the store was not "
                                 f"written by iictrl (or is damaged)")
            out.append(dict(zip(("case", "draw", "status", "reason",
                                 "metrics", "elapsed"), row)))
        return out

    def to_dataframe(self):
        """The stored cases as a `pandas.DataFrame` (one row per case;
        needs pandas, :func:`iictrl.frames.to_dataframe`)."""
        from .frames import to_dataframe
        return to_dataframe(self)

    def close(self):
        """Close the connection and release the writer's lock."""
        if self.con is not None:
            self.con.close()
            self.con = None
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
