"""The numba cache runs no code it did not generate (iictrl.backends.cache,
fused).

Each test plants code where the cache keeps files (the generated source,
numba's pickled index) and checks that the next load does not run it.
"""

import glob
import shutil
import os
import pickle
import stat
import sys

import numpy as np
import pytest

pytest.importorskip("numba")

from iictrl.backends import cache as _cache  # noqa: E402
from iictrl.backends import fused  # noqa: E402

IS_ROOT = hasattr(os, "getuid") and os.getuid() == 0


class _Plant:
    """Unpickling this runs code: it writes the marker file."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (exec, (f"open({self.marker!r}, 'w').write('ran')",))


def _text(tag):
    # the shape of a generated module (fused._Source.module), kept tiny
    return ("import numpy as np\n\n\n"
            "@_njit(nogil=True)\n"
            "def evaluate(x):\n"
            f"    return x + 1.0  # {tag}\n")


def _forget(text):
    import hashlib
    name = "iictrl_fused_" + hashlib.sha256(text.encode()).hexdigest()[:32]
    sys.modules.pop(name, None)
    return name


@pytest.fixture
def cache(tmp_path, monkeypatch):
    folder = tmp_path / "cache"
    monkeypatch.setenv("IICTRL_CACHE_DIR", str(folder))
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    return folder


def _plant_index(cache, marker, owner=None):
    """Replace numba's index files with a pickle that writes `marker`."""
    index = glob.glob(str(cache / "numba" / "*" / "*.nbi"))
    assert index, "numba wrote no index"
    for f in index:
        with open(f, "wb") as fh:
            fh.write(pickle.dumps(_Plant(str(marker))))
        if owner is not None:
            os.chown(f, owner, owner)


def _compile_once(text):
    _forget(text)
    mod = fused._load(text)
    assert mod.evaluate(1.0) == 2.0        # compiles, writes numba's cache
    _forget(text)
    return mod.__file__


def test_cache_created_private_under_open_umask(cache):
    old = os.umask(0)
    try:
        assert fused.cache_dir() == str(cache)
    finally:
        os.umask(old)
    assert stat.S_IMODE(os.stat(cache).st_mode) == 0o700


def test_planted_code_in_generated_source_does_not_run(cache, tmp_path):
    text = _text("source")
    path = _compile_once(text)
    marker = tmp_path / "ran"
    with open(path, "a") as fh:
        fh.write(f"\nopen({str(marker)!r}, 'w').write('ran')\n")
    mod = fused._load(text)
    assert mod.evaluate(2.0) == 3.0
    assert not marker.exists()
    with open(path) as fh:
        assert fh.read() == text              # rewritten to the true text
    _forget(text)


def test_planted_index_beside_tampered_source_does_not_run(cache, tmp_path):
    text = _text("index")
    path = _compile_once(text)
    marker = tmp_path / "ran"
    _plant_index(cache, marker)
    with open(path, "a") as fh:
        fh.write("# changed\n")
    assert fused._load(text).evaluate(1.0) == 2.0
    assert not marker.exists()
    _forget(text)


@pytest.mark.skipif(not IS_ROOT, reason="needs root to chown to another user")
def test_index_owned_by_another_user_is_refused(cache, tmp_path):
    text = _text("owner")
    _compile_once(text)
    marker = tmp_path / "ran"
    _plant_index(cache, marker, owner=65534)
    with pytest.warns(_cache.CacheWarning, match="owned by uid 65534"):
        mod = fused._load(text)
    assert mod.evaluate(1.0) == 2.0
    assert mod._CACHE is False and mod.__file__.startswith("<")
    assert not marker.exists()
    _forget(text)


@pytest.mark.skipif(not IS_ROOT, reason="needs root to chown to another user")
def test_folder_of_another_user_is_refused(cache, tmp_path):
    cache.mkdir(mode=0o700)
    os.chown(cache, 65534, 65534)
    with pytest.warns(_cache.CacheWarning, match="not private.*owned by"):
        assert fused.cache_dir() is None


def test_world_writable_folder_with_planted_index_is_refused(cache, tmp_path):
    text = _text("mode")
    _compile_once(text)
    marker = tmp_path / "ran"
    _plant_index(cache, marker)
    os.chmod(glob.glob(str(cache / "numba" / "*"))[0], 0o777)
    with pytest.warns(_cache.CacheWarning, match="writable by group"):
        mod = fused._load(text)
    assert mod.evaluate(1.0) == 2.0
    assert not marker.exists()
    _forget(text)


def test_symlinked_cache_folder_is_refused(tmp_path, monkeypatch):
    real = tmp_path / "real"
    real.mkdir(mode=0o700)
    (tmp_path / "link").symlink_to(real)
    monkeypatch.setenv("IICTRL_CACHE_DIR", str(tmp_path / "link"))
    with pytest.warns(_cache.CacheWarning, match="not a folder"):
        assert fused.cache_dir() is None


def test_unwritable_home_uses_a_private_temporary_folder(tmp_path,
                                                         monkeypatch):
    home = tmp_path / "home"
    home.mkdir()
    monkeypatch.delenv("IICTRL_CACHE_DIR", raising=False)
    monkeypatch.setenv("HOME", str(home))
    # a predictable shared name prepared by someone else is not used
    shared = tmp_path / f"iictrl-cache-{os.getuid()}"
    shared.mkdir(mode=0o777)
    monkeypatch.setattr(_cache.tempfile, "tempdir", str(tmp_path))
    monkeypatch.setattr(_cache, "_PRIVATE_TMP", [])
    real_mkdir = os.mkdir

    def read_only_home(path, mode=0o777):
        if str(path).startswith(str(home)):
            raise PermissionError(13, "Permission denied", str(path))
        return real_mkdir(path, mode)
    monkeypatch.setattr(_cache.os, "mkdir", read_only_home)
    got = fused.cache_dir()
    assert got is not None and got != str(shared)
    assert os.path.dirname(got) == str(tmp_path)
    assert stat.S_IMODE(os.stat(got).st_mode) == 0o700


def test_real_fused_loop_ignores_planted_code(cache, tmp_path, monkeypatch):
    """The probe of the issue: a real generated module, code appended."""
    import iictrl
    from iictrl.backends.compiled import compile_system
    from iictrl.studies.mds import mds_closed_loop
    for name in [m for m in sys.modules if m.startswith("iictrl_fused_")]:
        monkeypatch.delitem(sys.modules, name)   # loaded by earlier tests
    loop = mds_closed_loop("sigma")
    cs = compile_system(loop, backend="numba")
    path = cs.source_path
    assert path is not None and os.path.dirname(path) == str(cache)
    marker = tmp_path / "ran"
    with open(path, "a") as fh:
        fh.write(f"\nopen({str(marker)!r}, 'w').write('ran')\n")
    sys.modules.pop(os.path.basename(path)[:-3], None)
    cs2 = compile_system(loop, backend="numba")
    x = iictrl.initial_state(loop)
    u = np.zeros(cs2.ninputs)
    assert np.all(np.isfinite(cs2.dynamics(0.0, x, u)))
    assert not marker.exists()


# -- numba's own locations, the folders above, files on load ------------------
# (issue 33: planted index files of iictrl's fixed kernels ran; each probe
# runs a fresh process that compiles `integrators._rms`, the planted file's
# name, and checks the marker)
NOBODY = 65534
_PROBE = ("import numpy as np\n"
          "from iictrl.backends import integrators\n"
          "assert integrators._rms(np.ones(4)) == 1.0\n"
          "print('ok')\n")


def _index_name(module, qualname, lineno):
    return (f"{module}.{qualname}-{lineno}.py{sys.version_info[0]}"
            f"{sys.version_info[1]}{getattr(sys, 'abiflags', '')}.nbi")


def _plant_at(folder, marker, py_file, owner=None, mode=0o666):
    """A planted index of `integrators._rms` in `folder` (numba's name
    for it), as another user (`owner`) would leave it."""
    import ast
    tree = ast.parse(open(py_file).read())
    line = next(n.lineno for n in ast.walk(tree)
                if isinstance(n, ast.FunctionDef) and n.name == "_rms")
    # numba's co_firstlineno of a decorated function is the decorator's
    os.makedirs(folder, exist_ok=True)
    for lineno in (line - 1, line):
        f = os.path.join(folder, _index_name("integrators", "_rms", lineno))
        with open(f, "wb") as fh:
            fh.write(pickle.dumps(_Plant(str(marker))))
        os.chmod(f, mode)
        if owner is not None:
            os.chown(f, owner, owner)


def _run(code, env, user=None, cwd=None):
    import subprocess
    full = {k: v for k, v in os.environ.items()
            if k not in ("NUMBA_CACHE_DIR", "IICTRL_CACHE_DIR")}
    full.update(env)
    return subprocess.run([sys.executable, "-c", code], env=full,
                          capture_output=True, text=True, timeout=300,
                          user=user, cwd=cwd)


def _integrators_file():
    import importlib.util
    return importlib.util.find_spec("iictrl.backends.integrators").origin


def test_numba_cache_dir_of_another_user_is_never_read(tmp_path):
    """NUMBA_CACHE_DIR 0777, of another user, planted: not read at all
    (iictrl's functions keep their numba files in the private folder)."""
    from numba.core.caching import _CacheLocator
    shared = tmp_path / "numba-shared"
    shared.mkdir()
    os.chmod(shared, 0o777)
    owner = NOBODY if IS_ROOT else None
    if owner is not None:
        os.chown(shared, owner, owner)
    py = _integrators_file()
    marker = tmp_path / "ran"
    _plant_at(shared / _CacheLocator.get_suitable_cache_subpath(py),
              marker, py, owner)
    out = _run(_PROBE, {"NUMBA_CACHE_DIR": str(shared),
                        "IICTRL_CACHE_DIR": str(tmp_path / "private")})
    assert out.returncode == 0, out.stderr
    assert not marker.exists()
    assert "CacheWarning" not in out.stderr     # nothing to warn about
    # its numba files are in the private folder, private
    files = glob.glob(str(tmp_path / "private" / "numba" / "*" / "*"))
    assert any("_rms" in f for f in files)
    assert all(stat.S_IMODE(os.stat(f).st_mode) == 0o600 for f in files)


def test_package_pycache_and_user_numba_cache_are_never_read(tmp_path):
    """A copy of the package whose __pycache__ holds group/world-writable
    planted index files, and ~/.cache/numba planted 0777: neither is
    read (numba's in-tree and user-wide locations)."""
    from numba.core.caching import _CacheLocator
    import iictrl
    pkg = tmp_path / "site"
    shutil.copytree(os.path.dirname(iictrl.__file__), pkg / "iictrl",
                    ignore=shutil.ignore_patterns("__pycache__"))
    py = str(pkg / "iictrl" / "backends" / "integrators.py")
    marker = tmp_path / "ran"
    owner = NOBODY if IS_ROOT else None
    _plant_at(pkg / "iictrl" / "backends" / "__pycache__", marker, py,
              owner)
    home = tmp_path / "home"
    user_wide = home / ".cache" / "numba"
    _plant_at(user_wide / _CacheLocator.get_suitable_cache_subpath(py),
              marker, py, owner, mode=0o666)
    for d in (user_wide, *user_wide.iterdir()):
        os.chmod(d, 0o777)
    out = _run(_PROBE, {"HOME": str(home), "PYTHONPATH": str(pkg),
                        "XDG_CACHE_HOME": str(home / ".cache"),
                        "IICTRL_CACHE_DIR": str(tmp_path / "private")},
               cwd=str(tmp_path))
    assert out.returncode == 0, out.stderr
    assert not marker.exists()


@pytest.fixture
def open_tmp():
    """A folder others may enter (0755, in the temporary folder): pytest's
    own tmp_path lies under a 0700 folder, which shields what is below."""
    import tempfile
    from pathlib import Path
    path = tempfile.mkdtemp(prefix="iictrl-open-")
    os.chmod(path, 0o755)
    yield Path(path)
    shutil.rmtree(path, ignore_errors=True)


def test_folder_above_the_cache_writable_by_others_is_refused(open_tmp,
                                                              monkeypatch):
    """A folder above IICTRL_CACHE_DIR that another user can write (and
    so swap the cache folder in, renameat2 RENAME_EXCHANGE): refused
    before anything is opened, the warning naming it."""
    shared = open_tmp / "shared"
    shared.mkdir()
    os.chmod(shared, 0o777)
    cache = shared / "mine" / "cache"
    monkeypatch.setenv("IICTRL_CACHE_DIR", str(cache))
    with pytest.warns(_cache.CacheWarning,
                      match=r"shared'?, a folder above the cache, is "
                            r"writable by group or others without the "
                            r"sticky bit.*nothing loaded from disk"):
        assert fused.cache_dir() is None
    # the same folder with the sticky bit (as /tmp): accepted
    os.chmod(shared, 0o1777)
    assert fused.cache_dir() == str(cache)


@pytest.mark.skipif(not IS_ROOT, reason="needs root to chown to another user")
def test_folder_above_the_cache_of_another_user_is_refused(open_tmp,
                                                           monkeypatch):
    theirs = open_tmp / "theirs"
    theirs.mkdir(mode=0o755)
    mine = theirs / "mine"
    mine.mkdir(mode=0o700)
    os.chown(theirs, NOBODY, NOBODY)
    monkeypatch.setenv("IICTRL_CACHE_DIR", str(mine))
    with pytest.warns(_cache.CacheWarning,
                      match="a folder above the cache, is owned by uid"):
        assert fused.cache_dir() is None


def test_a_symlink_above_the_cache_is_resolved_then_checked(open_tmp,
                                                           monkeypatch):
    shared = open_tmp / "shared"
    shared.mkdir()
    os.chmod(shared, 0o777)
    (shared / "real").mkdir()
    (open_tmp / "via").symlink_to(shared / "real")
    monkeypatch.setenv("IICTRL_CACHE_DIR", str(open_tmp / "via" / "c"))
    with pytest.warns(_cache.CacheWarning, match="shared'?, a folder above"):
        assert fused.cache_dir() is None


def test_a_folder_nobody_else_may_enter_shields_what_is_below(open_tmp,
                                                             monkeypatch):
    """A 0777 folder inside a 0700 folder of the user (a home) cannot be
    reached by another user: accepted."""
    home = open_tmp / "home"
    home.mkdir(mode=0o700)
    (home / "sloppy").mkdir()
    os.chmod(home / "sloppy", 0o777)
    monkeypatch.setenv("IICTRL_CACHE_DIR", str(home / "sloppy" / "c"))
    assert fused.cache_dir() == str(home / "sloppy" / "c")
    os.chmod(home, 0o711)                    # others may pass through
    with pytest.warns(_cache.CacheWarning, match="sloppy'?, a folder above"):
        assert fused.cache_dir() is None


def test_cache_files_are_private_under_any_umask(cache):
    """Folders 0700, files 0600 whatever the umask (numba's own writer
    used the umask: 0666 under umask 000)."""
    text = _text("umask")
    old = os.umask(0)
    try:
        _compile_once(text)
    finally:
        os.umask(old)
    entries = [p for p in cache.rglob("*")]
    assert any(p.suffix == ".nbi" for p in entries)
    for p in entries:
        mode = stat.S_IMODE(p.lstat().st_mode)
        assert mode == (0o700 if p.is_dir() else 0o600), p


@pytest.mark.parametrize("attack", ["hard link", "group-writable",
                                    "symlink", "other owner"])
def test_a_cache_file_is_checked_again_when_it_is_loaded(cache, tmp_path,
                                                        monkeypatch, attack):
    """Between the folder's check and numba's read, a file that is not the
    user's own private regular file is not read (on its descriptor)."""
    if attack == "other owner" and not IS_ROOT:
        pytest.skip("needs root to chown to another user")
    text = _text(f"load {attack}")
    _compile_once(text)
    marker = tmp_path / "ran"
    _plant_index(cache, marker)
    index = glob.glob(str(cache / "numba" / "*" / "*.nbi"))
    assert _cache.check_private(str(cache)) is None
    for f in index:
        if attack == "hard link":
            os.link(f, tmp_path / (os.path.basename(f) + ".other"))
        elif attack == "group-writable":
            os.chmod(f, 0o660)
        elif attack == "symlink":
            os.rename(f, tmp_path / os.path.basename(f))
            os.symlink(tmp_path / os.path.basename(f), f)
        else:
            os.chown(f, NOBODY, NOBODY)
    # the load itself, past cache_dir's check of the folder
    monkeypatch.setattr(_cache, "check_private", lambda path, uid=None: None)
    with pytest.warns(_cache.CacheWarning, match="cache file refused"):
        mod = fused._load(text)
        assert mod.evaluate(1.0) == 2.0
    assert not marker.exists()
    _forget(text)


def _can_become(uid):
    """True when this process can run Python as `uid` (root, and an
    interpreter that user may execute)."""
    import subprocess
    if not IS_ROOT:
        return False
    try:
        return subprocess.run([sys.executable, "-c", "pass"], user=uid,
                              cwd="/", capture_output=True,
                              timeout=60).returncode == 0
    except OSError:
        return False


@pytest.mark.parametrize("how", ["simulated", "as another user"])
def test_read_only_home_and_install_use_a_private_temporary_folder(
        tmp_path, how):
    """Home and install read-only: numba's own locators found none ('no
    locator available' at import); iictrl uses a private mkdtemp folder,
    removed at exit. Simulated (any user): a copy of the package whose
    __pycache__ is a file, and a home that is a file; or run as an
    unprivileged user with a root-owned home (where one can be become)."""
    import tempfile
    import iictrl
    code = (_PROBE + "import iictrl.backends.kernels as k\n"
            "assert k.all_finite(np.ones(3))\n"
            "from iictrl.backends import cache\n"
            "print(cache._PRIVATE_TMP[0])\n")
    if how == "simulated":
        pkg = tmp_path / "site"
        shutil.copytree(os.path.dirname(iictrl.__file__), pkg / "iictrl",
                        ignore=shutil.ignore_patterns("__pycache__"))
        for d in pkg.rglob("*"):
            if d.is_dir():
                (d / "__pycache__").write_text("not a folder")
        home = tmp_path / "home-is-a-file"
        home.write_text("")
        out = _run(code, {"HOME": str(home), "PYTHONPATH": str(pkg),
                          "PYTHONDONTWRITEBYTECODE": "1",
                          "MPLCONFIGDIR": str(tmp_path / "mpl"),
                          "XDG_CACHE_HOME": str(home / "cache")},
                   cwd=str(tmp_path))
    else:
        if not _can_become(NOBODY):
            pytest.skip("cannot run Python as another user here")
        home = tempfile.mkdtemp(prefix="iictrl-ro-home-")
        os.chmod(home, 0o755)              # root's: read-only for nobody
        try:
            out = _run(code, {"HOME": home, "XDG_CACHE_HOME": home},
                       user=NOBODY, cwd=home)
        finally:
            shutil.rmtree(home)
    assert out.returncode == 0, out.stderr
    assert "no locator" not in out.stderr
    tmp = out.stdout.split()[-1]
    assert os.path.basename(tmp).startswith("iictrl-cache-")
    assert not os.path.exists(tmp)              # removed at exit
