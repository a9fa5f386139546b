"""Designs saved as TOML files: the gains and settings that rebuild a loop.

A loop's structure (its blocks and their equations) is code; its design
is numbers. A :class:`Design` holds the numbers — the
:class:`~iictrl.adaptive.StepGains` of each controller, step by step, and
the keyword settings of the function that builds the loop — and names
that function (``FILE.py:FUNCTION`` or ``package.module:FUNCTION``), so
that the file alone rebuilds the same loop:

.. code-block:: toml

    [design]
    build = "arm.py:arm_loop"       # build(gains, **settings) -> loop
    name = "arm, gains from the margins sweep"

    [settings]
    prefilter_omega = 2.0           # rad/s

    [[gains.ctrl]]                  # controller 'ctrl', step 1
    k = 2.0

    [[gains.ctrl]]                  # step 2
    k = 4.0
    r = [1.0, 1.0, 0.5]
    sigma = 0.05
    theta_c = [3.0, 0.4, 1.5]
    modification = [{kind = "DeadZone", e0 = 0.002}]

Numbers are written with Python's shortest round-trip form, so a loaded
design has the same floats bit for bit. The build function receives
``gains`` as a list of StepGains for a design of one controller, else as
``{controller name: [StepGains, ...]}``. ``iictrl montecarlo --loop
design.toml`` (and ``iictrl margins --loop``) take a design file where
they take a build function; loading it runs the build function's code.
Reading uses :mod:`tomllib` (Python 3.11; on 3.10 the ``tomli``
package, a dependency there).
"""

import dataclasses
import json
import math
import os
import re
from collections.abc import Mapping

import numpy as np

from .adaptive import (DeadZone, EModification, Projection, StepGains,
                       SwitchingSigma)

__all__ = ["Design"]

_MODIFICATIONS = {"SwitchingSigma": SwitchingSigma,
                  "EModification": EModification, "DeadZone": DeadZone,
                  "Projection": Projection}
_GAIN_FIELDS = tuple(f.name for f in dataclasses.fields(StepGains))
_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def _plain(value, where):
    """`value` as TOML-writable Python (floats, ints, bools, strings,
    lists, dicts); numpy arrays and scalars converted."""
    if isinstance(value, np.ndarray):
        return _plain(value.tolist(), where)
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value)
    if isinstance(value, str):
        return value
    if isinstance(value, (list, tuple)):
        return [_plain(v, f"{where}[{k}]") for k, v in enumerate(value)]
    if isinstance(value, Mapping):
        return {str(k): _plain(v, f"{where}.{k}") for k, v in value.items()}
    raise TypeError(f"{where}: {type(value).__name__} cannot be written to "
                    f"a design file (numbers, strings, booleans, lists and "
                    f"tables only)")


def _toml(value):
    """One TOML value (inline)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)                 # shortest round-trip form
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, list):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return "{" + ", ".join(f"{_key(k)} = {_toml(v)}"
                           for k, v in value.items()) + "}"


def _key(k):
    return k if _BARE.match(k) else json.dumps(k, ensure_ascii=False)


def _gains_table(g, where):
    """A StepGains as a plain table (None fields left out)."""
    out = {}
    for name in _GAIN_FIELDS:
        value = getattr(g, name)
        if value is None:
            continue
        if name == "modification":
            mods = value if isinstance(value, (tuple, list)) else (value,)
            value = [{"kind": type(m).__name__,
                      **{f.name: getattr(m, f.name)
                         for f in dataclasses.fields(m)}} for m in mods]
        out[name] = _plain(value, f"{where}.{name}")
    return out


def _gains_from(table, where):
    table = dict(table)
    unknown = [k for k in table if k not in _GAIN_FIELDS]
    if unknown:
        raise ValueError(f"{where}: unknown StepGains fields {unknown} "
                         f"(fields: {list(_GAIN_FIELDS)})")
    mods = table.pop("modification", None)
    if mods is not None:
        built = []
        for k, m in enumerate(mods):
            m = dict(m)
            kind = m.pop("kind", None)
            if kind not in _MODIFICATIONS:
                raise ValueError(f"{where}.modification[{k}]: kind must be "
                                 f"one of {sorted(_MODIFICATIONS)}, got "
                                 f"{kind!r}")
            built.append(_MODIFICATIONS[kind](**m))
        table["modification"] = tuple(built) if len(built) > 1 else built[0]
    if "k" not in table:
        raise ValueError(f"{where}: k is required")
    return StepGains(**table)


def _toml_reader():
    try:
        import tomllib
    except ImportError:                              # Python 3.10
        try:
            import tomli as tomllib
        except ImportError:
            raise ImportError("reading a design file needs Python >= 3.11 "
                              "(tomllib) or the tomli package") from None
    return tomllib


@dataclasses.dataclass
class Design:
    """The numbers of a loop, and the function that builds it from them.

    Parameters
    ----------
    gains : sequence of StepGains or mapping
        One StepGains per step of the loop's controller, or
        ``{controller name: [StepGains, ...]}`` for several controllers.
    settings : mapping, optional
        Keyword arguments of the build function: numbers, strings,
        booleans, lists and tables of them (units as the function
        documents them).
    build : str, optional
        The build function, ``FILE.py:FUNCTION`` (relative to the design
        file's folder) or ``package.module:FUNCTION``, called as
        ``build(gains, **settings)`` and returning a loop of
        :func:`~iictrl.wiring.closed_loop`.
    name : str, optional
        A description.
    """

    gains: object
    settings: Mapping = dataclasses.field(default_factory=dict)
    build: str | None = None
    name: str | None = None

    def __post_init__(self):
        if isinstance(self.gains, Mapping):
            self.gains = {str(c): list(g) for c, g in self.gains.items()}
            groups = self.gains.values()
        else:
            self.gains = list(self.gains)
            groups = [self.gains]
        for g in (x for group in groups for x in group):
            if not isinstance(g, StepGains):
                raise TypeError(f"gains must be StepGains, got "
                                f"{type(g).__name__}")
        self.settings = dict(self.settings or {})
        _plain(self.settings, "settings")           # writable, checked

    # -- TOML ---------------------------------------------------------
    def to_toml(self) -> str:
        """The design as TOML text (:meth:`from_toml` reads it back)."""
        lines = []
        head = {k: v for k, v in (("build", self.build), ("name", self.name))
                if v is not None}
        if head:
            lines.append("[design]")
            lines += [f"{k} = {_toml(v)}" for k, v in head.items()]
            lines.append("")
        if self.settings:
            lines.append("[settings]")
            lines += [f"{_key(k)} = {_toml(_plain(v, f'settings.{k}'))}"
                      for k, v in self.settings.items()]
            lines.append("")
        groups = self.gains if isinstance(self.gains, dict) \
            else {"": self.gains}
        for ctrl, steps in groups.items():
            table = f"gains.{_key(ctrl)}" if ctrl else "gains"
            for i, g in enumerate(steps):
                lines.append(f"[[{table}]]" + ("" if i else
                                               "   # step 1, 2, ... in order"))
                lines += [f"{k} = {_toml(v)}" for k, v in _gains_table(
                    g, f"{table}[{i}]").items()]
                lines.append("")
        return "\n".join(lines)

    @classmethod
    def from_toml(cls, text: str, where: str = "design") -> "Design":
        """A design from TOML text (ValueError naming what is wrong)."""
        tomllib = _toml_reader()
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"{where}: not valid TOML: {exc}") from None
        unknown = [k for k in data if k not in ("design", "settings",
                                                "gains")]
        if unknown:
            raise ValueError(f"{where}: unknown tables {unknown} (a design "
                             f"has [design], [settings] and [[gains]])")
        head = data.get("design", {})
        extra = [k for k in head if k not in ("build", "name")]
        if extra:
            raise ValueError(f"{where}: [design] has unknown keys {extra} "
                             f"(build, name)")
        raw = data.get("gains")
        if raw is None:
            raise ValueError(f"{where}: no [[gains]] table")
        if isinstance(raw, list):
            gains = [_gains_from(t, f"{where}: gains[{i}]")
                     for i, t in enumerate(raw)]
        else:
            gains = {c: [_gains_from(t, f"{where}: gains.{c}[{i}]")
                         for i, t in enumerate(steps)]
                     for c, steps in raw.items()}
        return cls(gains, data.get("settings", {}), head.get("build"),
                   head.get("name"))

    def save(self, path: str | os.PathLike) -> None:
        """Write the design to a TOML file."""
        with open(path, "w", encoding="utf-8") as fh:
            fh.write(self.to_toml())

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Design":
        """Read a design file; a relative ``FILE.py`` build path is taken
        from the file's folder."""
        path = os.fspath(path)
        try:
            with open(path, encoding="utf-8") as fh:
                text = fh.read()
        except OSError as exc:
            raise ValueError(f"design file {path!r} cannot be read "
                             f"({exc.strerror})") from None
        design = cls.from_toml(text, where=path)
        if design.build:
            where, sep, fun = design.build.rpartition(":")
            if where.endswith(".py") and not os.path.isabs(where):
                design.build = os.path.join(
                    os.path.dirname(os.path.abspath(path)), where) \
                    + sep + fun
        return design

    # -- the loop --------------------------------------------------------
    def loop(self):
        """The loop: ``build(gains, **settings)`` (loading the build
        function runs its code)."""
        from ._usercode import checked_loop, load_function
        if not self.build:
            raise ValueError("the design names no build function "
                             "([design] build = 'FILE.py:FUNCTION')")
        fun = load_function(self.build, "design build")
        loop = fun(self.gains, **self.settings)
        return checked_loop(loop, f"design build {self.build!r}")

    @classmethod
    def of_loop(cls, loop, settings=None, build=None, name=None):
        """The design of a loop's controllers
        (:func:`~iictrl.backstepping.ii_controller` blocks): one
        controller's gains as a list, several by block name."""
        from .backstepping import find_law
        laws = [(b.name, find_law(b)) for b in getattr(loop, "syslist", ())]
        laws = [(n, law) for n, law in laws if law is not None]
        if not laws:
            raise ValueError("the loop has no ii_controller block")
        gains = list(laws[0][1].gains) if len(laws) == 1 else {
            n: list(law.gains) for n, law in laws}
        return cls(gains, settings or {}, build, name)
