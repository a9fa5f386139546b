"""Loading a user's function by its spec, ``FILE.py:FUNCTION`` or
``package.module:FUNCTION`` (internal; the command line's ``--loop`` and
the build function of a design file). Loading runs the user's code."""

import importlib
import importlib.util
import os
import stat

__all__ = []


def load_function(spec, option="--loop"):
    """The function named by `spec`, ``FILE.py:FUNCTION`` or
    ``package.module:FUNCTION``.

    Raises
    ------
    ValueError
        Naming `option` and why: no ``:``, a file that is not a regular
        ``.py`` file, a module that cannot be imported, no such function.
    """
    if not isinstance(spec, str) or spec.count(":") != 1 or \
            not all(spec.split(":")):
        raise ValueError(f"{option} must be FILE.py:FUNCTION or "
                         f"package.module:FUNCTION, got {spec!r}")
    where, name = spec.split(":")
    if where.endswith(".py") or os.sep in where:
        try:
            st = os.stat(where)
        except OSError as exc:
            raise ValueError(f"{option} {where!r} cannot be read "
                             f"({exc.strerror})") from None
        if not stat.S_ISREG(st.st_mode) or not where.endswith(".py"):
            raise ValueError(f"{option} {where!r} is not a regular .py "
                             f"file")
        modname = "iictrl_user_" + os.path.splitext(
            os.path.basename(where))[0].replace("-", "_")
        spec_ = importlib.util.spec_from_file_location(modname, where)
        module = importlib.util.module_from_spec(spec_)
        try:
            spec_.loader.exec_module(module)
        except Exception as exc:
            raise ValueError(f"{option} {where!r} failed to load: "
                             f"{type(exc).__name__}: {exc}") from exc
    else:
        try:
            module = importlib.import_module(where)
        except Exception as exc:
            raise ValueError(f"{option}: module {where!r} cannot be "
                             f"imported ({type(exc).__name__}: {exc})"
                             ) from exc
    fun = getattr(module, name, None)
    if not callable(fun):
        raise ValueError(f"{option}: {where!r} has no function {name!r}")
    return fun


def checked_loop(loop, what):
    """`loop` if it is a loop of :func:`iictrl.closed_loop`; else
    ValueError saying that `what` (the function's name in the message)
    must return one."""
    if getattr(loop, "wiring", None) is None:
        raise ValueError(f"{what} must return a loop made by "
                         f"iictrl.closed_loop, got {type(loop).__name__}")
    return loop
