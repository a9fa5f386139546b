"""Uncertainty over named block parameters, for campaigns of any loop.

An :class:`Uncertainty` maps parameter names ``'block.param'`` (the block
of a loop made by :func:`~iictrl.wiring.closed_loop` and one of its
``params``) to distributions, :class:`Uniform` or :class:`Normal`. Case
`k` of seed `s` draws every parameter, in the order given, from its own
generator ``numpy.random.default_rng([s, k])``: a case's draw does not
depend on how the cases are chunked or which worker runs them.

The AHV study's ±40 % box over its aerodynamic coefficients is one such
box (of relative ΔC values, applied through the vehicle's own parameter
object); a user's box is usually absolute values of the parameters.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

__all__ = ["Uniform", "Normal", "Uncertainty"]


def _finite(value, what):
    from ._validate import real_scalar
    return real_scalar(value, what)


@dataclass(frozen=True)
class Uniform:
    """A parameter uniform in [low, high] (the parameter's unit).

    Parameters
    ----------
    low, high : float
        Finite bounds, ``low <= high`` (equal bounds fix the parameter).
    """

    low: float
    high: float

    def __post_init__(self):
        lo = _finite(self.low, "low")
        hi = _finite(self.high, "high")
        if not lo <= hi:
            raise ValueError(f"low must be <= high, got low = {lo!r}, "
                             f"high = {hi!r}")
        object.__setattr__(self, "low", lo)
        object.__setattr__(self, "high", hi)

    def sample(self, rng):
        """One value from `rng` (one double of the generator)."""
        return float(rng.uniform(self.low, self.high))

    def describe(self):
        """The distribution as JSON-able data (a store's identity)."""
        return ["uniform", self.low, self.high]


@dataclass(frozen=True)
class Normal:
    """A parameter normal with mean `mean` and standard deviation `std`.

    Parameters
    ----------
    mean : float
        The parameter's unit.
    std : float
        >= 0, the parameter's unit.
    """

    mean: float
    std: float

    def __post_init__(self):
        object.__setattr__(self, "mean", _finite(self.mean, "mean"))
        std = _finite(self.std, "std")
        if std < 0:
            raise ValueError(f"std must be >= 0, got {std!r}")
        object.__setattr__(self, "std", std)

    def sample(self, rng):
        """One value from `rng`."""
        return float(rng.normal(self.mean, self.std))

    def describe(self):
        """The distribution as JSON-able data (a store's identity)."""
        return ["normal", self.mean, self.std]


def _distribution(name, spec):
    if isinstance(spec, (Uniform, Normal)):
        return spec
    if isinstance(spec, (tuple, list)) and len(spec) == 2:
        return Uniform(*spec)
    raise TypeError(f"uncertainty[{name!r}] must be a Uniform, a Normal or "
                    f"a (low, high) pair, got {spec!r}")


class Uncertainty:
    """Distributions of named block parameters.

    Parameters
    ----------
    spec : mapping
        ``{'block.param': distribution}``, the distribution a
        :class:`Uniform`, a :class:`Normal`, or a ``(low, high)`` pair
        (uniform). The order of the mapping is the order of the draws.

    Examples
    --------
    >>> from iictrl import Uncertainty, Normal
    >>> box = Uncertainty({"arm.m": (0.8, 1.2), "arm.b": Normal(0.1, 0.01)})
    >>> sorted(box.draw(seed=0, case=3))
    ['arm.b', 'arm.m']
    """

    def __init__(self, spec: Mapping):
        if isinstance(spec, Uncertainty):
            spec = spec.spec
        if not isinstance(spec, Mapping):
            raise TypeError(f"uncertainty must be a mapping of 'block.param' "
                            f"to distributions, got {type(spec).__name__}")
        out = {}
        for name, dist in spec.items():
            if not isinstance(name, str) or name.count(".") != 1 or \
                    not all(name.split(".")):
                raise ValueError(f"uncertainty: parameter names are "
                                 f"'block.param', got {name!r}")
            out[name] = _distribution(name, dist)
        self.spec = out

    @property
    def names(self):
        """The parameter names, in draw order."""
        return tuple(self.spec)

    def __len__(self):
        return len(self.spec)

    def __eq__(self, other):
        return isinstance(other, Uncertainty) and self.spec == other.spec

    def __repr__(self):
        return f"Uncertainty({self.spec!r})"

    def draw(self, seed: int, case: int) -> dict:
        """The parameters of case `case`: ``{'block.param': value}``."""
        for what, v in (("seed", seed), ("case", case)):
            if not (isinstance(v, (int, np.integer))
                    and not isinstance(v, bool) and v >= 0):
                raise ValueError(f"{what} must be an integer >= 0, got "
                                 f"{v!r}")
        rng = np.random.default_rng([int(seed), int(case)])
        return {n: d.sample(rng) for n, d in self.spec.items()}

    def describe(self):
        """``[[name, kind, a, b], ...]``: the campaign store's record."""
        return [[n, *d.describe()] for n, d in self.spec.items()]

    def check_loop(self, loop):
        """Refuse names that are not a parameter of a block of `loop`
        (ValueError naming the name and the block's parameters)."""
        blocks = {b.name: b for b in loop.syslist}
        for name in self.spec:
            blk, par = name.split(".")
            if blk not in blocks:
                raise ValueError(f"uncertainty: {name!r}: the loop has no "
                                 f"block {blk!r} (blocks: "
                                 f"{sorted(blocks)})")
            have = getattr(blocks[blk], "params", None) or {}
            if par not in have:
                raise ValueError(f"uncertainty: {name!r}: block {blk!r} has "
                                 f"no parameter {par!r} (its parameters: "
                                 f"{sorted(have)})")
            value = have[par]
            if isinstance(value, bool) or not isinstance(
                    value, (int, float, np.number, np.ndarray)) or \
                    np.ndim(value) != 0:
                raise ValueError(f"uncertainty: {name!r} is not a scalar "
                                 f"parameter (it is {value!r})")

    def batch_params(self, draws):
        """``{block: {param: array over the cases}}`` of `draws`, for
        :func:`~iictrl.backends.compiled.simulate_batch`."""
        out = {}
        for name in self.spec:
            blk, par = name.split(".")
            out.setdefault(blk, {})[par] = np.array(
                [d[name] for d in draws], float)
        return out

