"""Parameters of the air-breathing hypersonic vehicle (AHV) models.

Provenance (see ``docs/ahv-model-card.md``):

* Rigid curve-fit model: Parker et al., J. Guidance, Control, and Dynamics
  30(3), 2007, as reproduced in public course and research code (the copies
  agree; where they differ, the value that reproduces the published Mach 8
  trim is used: I_yy = 5.0e5, C_M^0 = +0.18979).
* Thrust in the paper's dimensionless form C_T = β/(q̄0 S), with q̄0 the
  dynamic pressure of the nominal trim (h = 85,000 ft, V = 7846.4 ft/s):
  computed from β here, never typed in.
* Flexible modes, their generalized forces and the η couplings, and the
  canard terms are **not published** in any source reachable here. The
  values of :class:`FlexibleParameters` are ILLUSTRATIVE, chosen as the
  model card explains; the canard is kept in the structure with k_ec = 0.

Units are US customary, per foot of span: slug, ft, s, lbf, rad.
"""

import copy
import dataclasses
import json
import math
import numbers
from dataclasses import dataclass, field, fields

import numpy as np

__all__ = ["AHVParameters", "FlexibleParameters", "THRUST_COEFFICIENTS",
           "COEFFICIENT_FAMILIES", "PAPER_HARD_CASE", "NOMINAL_TRIM_V",
           "NOMINAL_TRIM_H", "ETA0"]

#: Nominal trim of the paper: V [ft/s], h [ft].
NOMINAL_TRIM_V = 7846.4
NOMINAL_TRIM_H = 85000.0
#: The paper's initial flexible state η0 = [η1, η̇1, η2, η̇2, η3, η̇3].
ETA0 = (0.594, 0.0, -0.0976, 0.0, -0.0335, 0.0)

#: Dimensionless thrust coefficients and the β of Parker's fit they scale.
THRUST_COEFFICIENTS = {
    "CT_phi_a3": "beta1", "CT_phi_a2": "beta3", "CT_phi_a1": "beta5",
    "CT_phi": "beta7", "CT_3": "beta2", "CT_2": "beta4", "CT_1": "beta6",
    "CT_0": "beta8",
}

_AERO = {
    "L": ("CL_alpha", "CL_de", "CL_0", "CL_dc"),
    "D": ("CD_alpha2", "CD_alpha", "CD_de2", "CD_de", "CD_0", "CD_dc2",
          "CD_dc"),
    "M": ("CM_alpha2", "CM_alpha", "CM_0", "CM_de", "CM_dc"),
}
#: Coefficient names per family, for ΔC by family (L, D, M, T).
COEFFICIENT_FAMILIES = {**_AERO, "T": tuple(THRUST_COEFFICIENTS)}

#: The paper's hard case: ΔC_L = ΔC_T = −0.4, ΔC_D = ΔC_M = +0.4.
PAPER_HARD_CASE = {"L": -0.4, "T": -0.4, "D": 0.4, "M": 0.4}


@dataclass(frozen=True)
class FlexibleParameters:
    """Three flexible modes and their couplings — ILLUSTRATIVE values.

    No public source gives the Bolender–Doman flexible data; these values
    are representative (light damping, first bending mode near 20 rad/s,
    couplings that move the rigid trim by a few percent at most) and are
    calibrated so that the static deflection at the nominal trim equals the
    paper's η0 position components (see
    :func:`~iictrl.plants.ahv.calibrate_flexible`).

    Modes: η̈_i = −2ζ_iω_i η̇_i − ω_i² η_i + N_i with the generalized force N_i
    = q̄ (n_i^α² α² + n_i^α α + n_i^0 + n_i^δe δe + Σ_j n_ij^η η_j) [1/s²]; η_i
    is a modal coordinate [-]. Couplings add Σ_j C_X^ηj η_j to the coefficient
    C_X of lift (L), drag (D), moment (M) and thrust (T, added to the
    φ-independent part of the dimensionless thrust).

    Attributes
    ----------
    omega : tuple of 3 float
        Natural frequencies ω_i [rad/s].
    zeta : tuple of 3 float
        Damping ratios ζ_i [-].
    n_alpha2, n_alpha, n_0, n_de : tuple of 3 float
        Generalized-force coefficients [1/(s²·psf)], per rad², rad, 1,
        rad of δe (psf = lbf/ft²).
    n_eta : tuple of 3 tuples of 3 float
        Aerodynamic stiffness n_ij^η [1/(s²·psf)]: row i, column j.
    CL_eta, CD_eta, CM_eta, CT_eta : tuple of 3 float
        Couplings of η_j into C_L, C_D, C_M, C_T [-].
    """

    omega: tuple = (20.0, 50.0, 100.0)
    zeta: tuple = (0.02, 0.02, 0.02)
    n_alpha2: tuple = (0.0, 0.0, 0.0)
    n_alpha: tuple = (2.4, -1.6, -1.1)
    n_0: tuple = (0.0, 0.0, 0.0)
    n_de: tuple = (0.5, -0.3, -0.2)
    n_eta: tuple = ((-0.01, 0.0, 0.0), (0.0, -0.005, 0.0),
                    (0.0, 0.0, -0.002))
    CL_eta: tuple = (0.004, -0.002, 0.002)
    CD_eta: tuple = (0.0005, 0.0002, 0.0002)
    CM_eta: tuple = (0.002, -0.001, 0.001)
    CT_eta: tuple = (0.0, 0.0, 0.0)

    def __post_init__(self):
        try:
            rows = tuple(tuple(float(x) for x in row) for row in self.n_eta)
        except (TypeError, ValueError):
            raise TypeError(f"flexible.n_eta must be 3 rows of 3 real "
                            f"numbers, got {self.n_eta!r}") from None
        if len(rows) != 3 or any(len(r) != 3 for r in rows) or not all(
                math.isfinite(x) for r in rows for x in r):
            raise ValueError(f"flexible.n_eta must be 3 rows of 3 finite "
                             f"numbers, got {self.n_eta!r}")
        object.__setattr__(self, "n_eta", rows)
        for f in fields(self):
            if f.name == "n_eta":
                continue
            val = getattr(self, f.name)
            try:
                arr = tuple(float(x) for x in val)
            except (TypeError, ValueError):
                raise TypeError(f"flexible.{f.name} must be 3 real numbers, "
                                f"got {val!r}") from None
            if len(arr) != 3 or not all(math.isfinite(x) for x in arr):
                raise ValueError(f"flexible.{f.name} must be 3 finite "
                                 f"numbers, got {val!r}")
            object.__setattr__(self, f.name, arr)
        if min(self.omega) <= 0:
            raise ValueError(f"flexible.omega must be > 0, got {self.omega}")
        if min(self.zeta) < 0:
            raise ValueError(f"flexible.zeta must be >= 0, got {self.zeta}")

    def without_couplings(self):
        """The same modes with every coupling into the forces set to 0."""
        return dataclasses.replace(self, CL_eta=(0.0,) * 3,
                                   CD_eta=(0.0,) * 3, CM_eta=(0.0,) * 3,
                                   CT_eta=(0.0,) * 3)


#: Largest uncertainty ΔC_j (a coefficient at 11 times its fit is no
#: longer the vehicle of the model; the paper's box is ±0.4).
MAX_DELTA = 10.0


def _check(name, value, positive=False):
    """A finite real number (numpy scalars included) as a float."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(
            value, numbers.Real):
        raise TypeError(f"{name} must be a real number, got {value!r}")
    try:
        value = float(value)
    except OverflowError:
        raise ValueError(f"{name} must be finite, got a number too large "
                         f"for a float ({str(value)[:20]}...)") from None
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if positive and value <= 0:
        raise ValueError(f"{name} must be > 0, got {value!r}")
    return value


def _check_delta(name, value):
    """An uncertainty ΔC in (−1, MAX_DELTA]."""
    val = _check(name, value)
    if not -1 < val <= MAX_DELTA:
        raise ValueError(f"{name} must be in (-1, {MAX_DELTA:g}] (C_j keeps "
                         f"its sign and stays within {MAX_DELTA + 1:g} times "
                         f"its fit), got {val}")
    return val


@dataclass(frozen=True)
class AHVParameters:
    """Constants and coefficients of the AHV models (US units, per ft span).

    Defaults are the rigid curve-fit model of Parker et al. (2007) and
    ILLUSTRATIVE flexible data; see the module docstring and the model
    card. Every field is a float unless noted.

    Attributes
    ----------
    m : mass [slug/ft] (300)
    Iyy : pitch inertia [slug·ft²/ft] (5.0e5)
    S : reference area [ft²/ft] (17)
    cbar : mean aerodynamic chord [ft] (17)
    zT : thrust moment arm [ft] (8.36)
    g : gravity [ft/s²] (32.17)
    rho0 : density at h0 [slug/ft³] (6.7429e-5)
    h0 : reference altitude [ft] (85,000)
    hs : scale height [ft] (21,358.8); ρ = ρ0 exp(−(h − h0)/hs)
    CL_alpha, CL_de, CL_0 : lift coefficients [1/rad, 1/rad, -]
    CD_alpha2, CD_alpha, CD_de2, CD_de, CD_0 : drag coefficients
        [1/rad², 1/rad, 1/rad², 1/rad, -]
    CM_alpha2, CM_alpha, CM_0, CM_de : moment coefficients
        [1/rad², 1/rad, -, 1/rad]
    beta1 ... beta8 : Parker thrust fit [lbf/ft]
    V_ref, h_ref : flight condition of q̄0 for C_T = β/(q̄0 S) [ft/s, ft]
    k_ec : canard gang ratio δc = k_ec δe [-] (0: no canard)
    CL_dc, CD_dc2, CD_dc, CM_dc : canard coefficients (0; not published)
    flexible : FlexibleParameters (ILLUSTRATIVE)
    scale : dict
        Multiplicative factors (1 + ΔC_j) applied to aerodynamic and thrust
        coefficients by :meth:`with_uncertainty`; empty when nominal.
    """

    m: float = 300.0
    Iyy: float = 5.0e5
    S: float = 17.0
    cbar: float = 17.0
    zT: float = 8.36
    g: float = 32.17
    rho0: float = 6.7429e-5
    h0: float = 85000.0
    hs: float = 21358.8
    CL_alpha: float = 4.6773
    CL_de: float = 0.76224
    CL_0: float = -0.018714
    CD_alpha2: float = 5.8224
    CD_alpha: float = -0.045315
    CD_de2: float = 0.81993
    CD_de: float = 2.7699e-4
    CD_0: float = 0.010131
    CM_alpha2: float = 6.2926
    CM_alpha: float = 2.1335
    CM_0: float = 0.18979
    CM_de: float = -1.2897
    beta1: float = -3.7693e5
    beta2: float = -3.7225e4
    beta3: float = 2.6814e4
    beta4: float = -1.7277e4
    beta5: float = 3.5542e4
    beta6: float = -2.4216e3
    beta7: float = 6.3785e3
    beta8: float = -1.0090e2
    V_ref: float = NOMINAL_TRIM_V
    h_ref: float = NOMINAL_TRIM_H
    k_ec: float = 0.0
    CL_dc: float = 0.0
    CD_dc2: float = 0.0
    CD_dc: float = 0.0
    CM_dc: float = 0.0
    flexible: FlexibleParameters = field(default_factory=FlexibleParameters)
    scale: dict = field(default_factory=dict)

    _POSITIVE = ("m", "Iyy", "S", "cbar", "g", "rho0", "hs", "V_ref")

    def __post_init__(self):
        for f in fields(self):
            if f.name in ("flexible", "scale"):
                continue
            object.__setattr__(self, f.name, _check(
                f.name, getattr(self, f.name), f.name in self._POSITIVE))
        if not isinstance(self.flexible, FlexibleParameters):
            raise TypeError(f"flexible must be a FlexibleParameters, got "
                            f"{type(self.flexible).__name__}")
        if not isinstance(self.scale, dict):
            raise TypeError(f"scale must be a dict {{coefficient: factor}}, "
                            f"got {type(self.scale).__name__}")
        scale = dict(self.scale)
        for key, val in scale.items():
            if key not in self.coefficient_names():
                raise ValueError(f"scale: unknown coefficient {key!r}; "
                                 f"allowed {self.coefficient_names()}")
            # a factor 1 + ΔC: the same range as with_uncertainty's ΔC
            val = _check(f"scale[{key!r}]", val)
            if not 0 < val <= 1 + MAX_DELTA:
                raise ValueError(f"scale[{key!r}] must be in (0, "
                                 f"{1 + MAX_DELTA:g}] (a factor 1 + ΔC with "
                                 f"ΔC in (-1, {MAX_DELTA:g}]: C_j keeps its "
                                 f"sign), got {val}")
            scale[key] = val
        object.__setattr__(self, "scale", scale)
        try:
            qbar = self.qbar_ref
        except OverflowError:
            qbar = math.inf
        if not (math.isfinite(qbar) and qbar > 0):
            raise ValueError(f"V_ref = {self.V_ref:g} ft/s and h_ref = "
                             f"{self.h_ref:g} ft give a dynamic pressure "
                             f"q̄0 = {qbar:g} lbf/ft², outside (0, inf): "
                             f"the thrust coefficients β/(q̄0 S) are "
                             f"undefined")
        bad = [n for n, c in self.coefficients().items()
               if not math.isfinite(c)]
        if bad:
            raise ValueError(f"coefficients {bad} are not finite (check "
                             f"their fits, scale, S and q̄0)")

    # -- coefficients ---------------------------------------------------------
    @staticmethod
    def coefficient_names():
        """Names of every coefficient ΔC can apply to."""
        return [n for fam in COEFFICIENT_FAMILIES.values() for n in fam]

    @property
    def qbar_ref(self):
        """q̄0 = ½ ρ(h_ref) V_ref² [lbf/ft²] (2075.667 nominally)."""
        rho = self.rho0 * math.exp(-(self.h_ref - self.h0) / self.hs)
        return 0.5 * rho * self.V_ref ** 2

    def coefficient(self, name):
        """Value of a coefficient including its uncertainty factor.

        Thrust coefficients are C_T = β/(q̄0 S) (paper's dimensionless
        form); every name of :attr:`COEFFICIENT_FAMILIES` is accepted.
        """
        if name in THRUST_COEFFICIENTS:
            base = getattr(self, THRUST_COEFFICIENTS[name]) / (
                self.qbar_ref * self.S)
        elif name in self.coefficient_names():
            base = getattr(self, name)
        else:
            raise ValueError(f"unknown coefficient {name!r}; allowed "
                             f"{self.coefficient_names()}")
        return base * self.scale.get(name, 1.0)

    def coefficients(self):
        """``{name: value}`` of every coefficient, uncertainty applied.

        Computed once per object (the object is frozen) and cached: the
        force model reads it on every right-hand-side call.
        """
        cache = self.__dict__.get("_coefficients")
        if cache is None:
            cache = {n: self.coefficient(n) for n in self.coefficient_names()}
            object.__setattr__(self, "_coefficients", cache)
        return cache

    def with_uncertainty_batch(self, deltas):
        """Parameters for a batch of N cases, one ΔC draw per case.

        For the batched simulation path (:mod:`iictrl.backends.compiled`) only:
        the uncertainty factors become arrays of shape (N,), which the force
        model broadcasts over; every other use needs scalar parameters
        (:meth:`with_uncertainty`).

        Parameters
        ----------
        deltas : sequence of dict
            N draws ``{coefficient name or family: ΔC}`` (as for
            :meth:`with_uncertainty`; each ΔC > −1).

        Returns
        -------
        AHVParameters
            A copy whose ``scale`` maps every coefficient to an (N,) array
            of (1 + ΔC_j) factors, compounded with this object's.
        """
        deltas = list(deltas)
        if not deltas:
            raise ValueError("deltas must hold at least one draw")
        names = self.coefficient_names()
        per_case = [self._scaled(d) for d in deltas]
        scale = {n: np.array([sc.get(n, 1.0) for sc in per_case])
                 for n in names}
        # the check __post_init__ makes of each case's factors
        for n, v in scale.items():
            bad = np.flatnonzero(~((v > 0) & (v <= 1 + MAX_DELTA)))
            if bad.size:
                raise ValueError(
                    f"draw {int(bad[0])}: scale[{n!r}] must be in (0, "
                    f"{1 + MAX_DELTA:g}] (a factor 1 + ΔC with ΔC in (-1, "
                    f"{MAX_DELTA:g}]: C_j keeps its sign), got "
                    f"{v[bad[0]]}")
        out = copy.copy(self)
        out.__dict__.pop("_coefficients", None)
        object.__setattr__(out, "scale", scale)
        return out

    def take_cases(self, idx):
        """The cases `idx` of a batch made by :meth:`with_uncertainty_batch`
        (unchanged if this object is not a batch)."""
        if not any(isinstance(v, np.ndarray) for v in self.scale.values()):
            return self
        out = copy.copy(self)
        out.__dict__.pop("_coefficients", None)
        object.__setattr__(out, "scale", {
            k: (v[idx] if isinstance(v, np.ndarray) else v)
            for k, v in self.scale.items()})
        return out

    # -- uncertainty ----------------------------------------------------------
    def with_uncertainty(self, deltas=None, **families):
        """Parameters with C_j = C_j* (1 + ΔC_j).

        Parameters
        ----------
        deltas : dict or str, optional
            ``{coefficient name or family 'L'|'D'|'M'|'T': ΔC}``, or the
            name ``'paper'`` for :data:`PAPER_HARD_CASE`. A coefficient
            name overrides its family's value.
        **families
            Shorthand, for example ``L=-0.4``.

        Returns
        -------
        AHVParameters
            A new object; ΔC compounds with any uncertainty already applied.
        """
        return dataclasses.replace(self, scale=self._scaled(deltas,
                                                            families))

    def _scaled(self, deltas, families=None):
        """The ``scale`` of :meth:`with_uncertainty` (arguments as there),
        checked, without making the object."""
        if isinstance(deltas, str):
            if deltas != "paper":
                raise ValueError(f"deltas: unknown case {deltas!r}; allowed "
                                 f"'paper' or a dict")
            deltas = PAPER_HARD_CASE
        spec = dict(deltas or {})
        spec.update(families or {})
        per = {}
        # families first, so that a coefficient named explicitly overrides
        for key in sorted(spec, key=lambda k: k not in COEFFICIENT_FAMILIES):
            val = _check_delta(f"ΔC[{key!r}]", spec[key])
            if key in COEFFICIENT_FAMILIES:
                per.update(dict.fromkeys(COEFFICIENT_FAMILIES[key], val))
            elif key in self.coefficient_names():
                per[key] = val
            else:
                raise ValueError(f"ΔC: unknown coefficient or family {key!r};"
                                 f" allowed {list(COEFFICIENT_FAMILIES)} or "
                                 f"{self.coefficient_names()}")
        scale = dict(self.scale)
        for name, val in per.items():
            scale[name] = scale.get(name, 1.0) * (1.0 + val)
        return scale

    # -- files ----------------------------------------------------------------
    def to_dict(self):
        """Plain-dict form (JSON/TOML-ready)."""
        out = {f.name: getattr(self, f.name) for f in fields(self)
               if f.name not in ("flexible", "scale")}
        out["flexible"] = {
            k: [list(r) for r in v] if k == "n_eta" else list(v)
            for k, v in dataclasses.asdict(self.flexible).items()}
        out["scale"] = dict(self.scale)
        return out

    @classmethod
    def from_dict(cls, data, source="data"):
        """Build from a dict; unknown keys raise ValueError naming them."""
        if not isinstance(data, dict):
            raise ValueError(f"{source}: expected a table/object of "
                             f"parameters, got {type(data).__name__}")
        names = {f.name for f in fields(cls)}
        unknown = set(data) - names
        if unknown:
            raise ValueError(f"{source}: unknown parameter(s) "
                             f"{sorted(unknown)}")
        kwargs = dict(data)
        if "flexible" in kwargs:
            flex = kwargs["flexible"]
            if not isinstance(flex, dict):
                raise ValueError(f"{source}: 'flexible' must be a table")
            fnames = {f.name for f in fields(FlexibleParameters)}
            bad = set(flex) - fnames
            if bad:
                raise ValueError(f"{source}: unknown flexible parameter(s) "
                                 f"{sorted(bad)}")
        try:
            if "flexible" in kwargs:
                kwargs["flexible"] = FlexibleParameters(**kwargs["flexible"])
            return cls(**kwargs)
        except (TypeError, ValueError) as exc:
            raise type(exc)(f"{source}: {exc}") from None

    def save(self, path):
        """Write to a JSON file (``.json``)."""
        if not str(path).endswith(".json"):
            raise ValueError(f"path must end in .json, got {path!r}")
        with open(path, "w") as fh:
            json.dump(self.to_dict(), fh, indent=2)

    @classmethod
    def load(cls, path):
        """Read a ``.json`` or ``.toml`` file (partial files allowed).

        Missing entries keep their defaults; an unknown or malformed entry
        raises ValueError naming the field and the file. Only regular
        files of at most 1 MiB are read (not devices, FIFOs or folders),
        and nesting deeper than Python's recursion limit is refused.
        """
        from .._limits import read_capped
        path = str(path)
        kind = "TOML" if path.endswith(".toml") else "JSON"
        if not path.endswith((".json", ".toml")):
            raise ValueError(f"path must end in .json or .toml, got "
                             f"{path!r}")
        raw = read_capped(path, "parameter file", binary=True)
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise ValueError(f"{path}: not valid {kind}: not UTF-8 text "
                             f"({exc.reason} at byte {exc.start})") from None
        try:
            if kind == "TOML":
                try:
                    import tomllib
                except ImportError:      # Python 3.10
                    raise ValueError(f"{path}: reading TOML needs Python "
                                     f">= 3.11 (tomllib); use a .json "
                                     f"file") from None
                data = tomllib.loads(text)
            else:
                data = json.loads(text)
        except RecursionError:
            raise ValueError(f"{path}: not valid {kind}: nested too deeply"
                             ) from None
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: not valid JSON: {exc}") from None
        except ValueError as exc:
            # tomllib.TOMLDecodeError is a ValueError; so is a JSON number
            # with more digits than Python converts
            if type(exc).__name__ == "TOMLDecodeError":
                raise ValueError(f"{path}: not valid TOML: {exc}") from None
            raise ValueError(f"{path}: not valid {kind}: {exc}") from None
        try:
            return cls.from_dict(data, source=path)
        except RecursionError:
            raise ValueError(f"{path}: nested too deeply") from None

    def theta_as_array(self, names):
        """Coefficient values for a list of names, as an array."""
        return np.array([self.coefficient(n) for n in names])
