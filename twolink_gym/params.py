"""Physical parameters of the arm and the paper's controller gains.

The paper (section 5.3) gives the link lengths and masses of its 2-DoF arm and one set of gains,
``k1 = diag{580, 580}``, ``k2 = diag{50, 50}``, ``Kr = diag{30, 30}``, ``mu1 = diag{40, 40}``,
``mu2 = diag{40, 40}``; these are the defaults here.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, NamedTuple, TypeVar

import numpy as np
import tomli_w

from .errors import InputError
from .files import atomic_write_text, check_finite_tree, read_settings
from .validation import check_choice, check_fields, check_per_joint, check_real

__all__ = ["ArmParams", "BaseParameters", "Gains", "GainSet", "LC_MAX", "PerJoint"]

PerJoint = float | tuple[float, float]
"""A gain: a scalar (the same on both joints) or a per-joint pair (joint 1, joint 2)."""

_G = TypeVar("_G", bound="GainSet")


class BaseParameters(NamedTuple):
    """The base (identifiable) inertial parameters of the planar two-link arm.

    The equations of motion depend on the masses, centres of mass and inertias only through
    these five numbers (:mod:`twolink_gym.dynamics`, docs/model.md):

    - ``a1`` [kg m^2] = m1 lc1^2 + I1 + m2 (L1^2 + lc2^2) + I2: M11 = a1 + 2 a2 cos q2;
    - ``a2`` [kg m^2] = m2 L1 lc2: the coupling, in M11, M12 and the Coriolis vector;
    - ``a3`` [kg m^2] = m2 lc2^2 + I2: M22 = a3, M12 = a3 + a2 cos q2;
    - ``b1`` [kg m] = m1 lc1 + m2 L1: link 1's first moment (the elbow's mass at L1 included);
    - ``b2`` [kg m] = m2 lc2: link 2's first moment; V = g (b1 cos q1 + b2 cos(q1 + q2)).

    A tip payload counts as part of link 2 (:meth:`ArmParams.with_payload`). For a rigid arm
    with its centres of mass on the links' lines, ``a2 = L1 b2`` always: with L1 known, four of
    the five are independent (a1, a3, b1, b2), which is what a calibration can identify.
    """

    a1: float
    a2: float
    a3: float
    b1: float
    b2: float


LC_MAX = 1.5
"""A centre of mass may lie at most ``LC_MAX`` link lengths from its joint (docs/model.md)."""


@dataclass(frozen=True)
class ArmParams:
    r"""Geometry and inertia of the two-link arm (paper section 5.3, Appendix A, generalised).

    Links of length ``L1``, ``L2`` [m] and masses ``m1``, ``m2`` [kg] move in the vertical plane
    under gravity ``g`` [m/s^2]. Angles are measured from the upward vertical (docs/design.md
    §1), so ``q = 0`` is the arm straight up.

    Link ``j``'s centre of mass lies on the link's line at ``lcj`` [m] from its joint, with the
    inertia ``Ij`` [kg m^2] about it (perpendicular to the plane). The defaults ``lcj = None``
    (the link's end, ``lcj = Lj``, following a change of ``Lj``) and ``Ij = 0`` are the
    paper's point masses: with them every formula is the point-mass one, to the last bit
    (:meth:`dynamics_constants`). A motor at the elbow is part of link 1's mass at ``lc1 =
    L1`` (fold it in by the usual centre-of-mass and parallel-axis sums). A centre of mass off
    the link's line (a perpendicular offset) is not modelled: it would add ``sin q2`` terms to
    the inertia matrix and a fifth base parameter.

    Ranges: ``0 <= lcj <= 1.5 Lj`` (:data:`LC_MAX`; a centre beyond the end is physical -- a
    gripper or motor past the last joint -- but not by more than half a link, which catches a
    value in the wrong unit), ``Ij >= 0``, and each link must have inertia about its own joint
    (``mj lcj^2 + Ij > 0``), which keeps the inertia matrix positive definite at every q.

    ``coriolis`` selects the velocity-product vector: ``"lagrange"`` (default, the
    Euler-Lagrange result, energy-consistent) or ``"appendix"`` (the paper's Appendix A as
    printed, whose second row ``-a2 sin(q2) dq1 dq2`` is not energy-consistent).

    Examples

    >>> from twolink_gym import ArmParams
    >>> paper = ArmParams()
    >>> paper.centres_of_mass, paper.is_point_mass       # [m]
    ((0.32, 0.36), True)
    >>> rig = paper.replace(lc1=0.14, I1=3.3e-3, lc2=0.17, I2=7.8e-3)
    >>> [round(x, 5) for x in rig.base_parameters()]     # a1, a2, a3 [kg m^2], b1, b2 [kg m]
    [0.11346, 0.03928, 0.02867, 0.28508, 0.12274]
    """

    L1: float = 0.320
    L2: float = 0.360
    m1: float = 0.386
    m2: float = 0.722
    g: float = 9.81
    coriolis: str = "lagrange"
    lc1: float | None = None
    lc2: float | None = None
    I1: float = 0.0
    I2: float = 0.0

    def __post_init__(self) -> None:
        for name in ("L1", "L2", "m1", "m2"):
            object.__setattr__(
                self, name, check_real(name, getattr(self, name), low=0.0, low_open=True)
            )
        object.__setattr__(self, "g", check_real("g", self.g, low=0.0))
        check_choice("coriolis", self.coriolis, ("lagrange", "appendix"))
        for j in ("1", "2"):
            length = getattr(self, "L" + j)
            lc = getattr(self, "lc" + j)
            if lc is not None:
                object.__setattr__(self, "lc" + j, check_real(
                    f"lc{j} (centre of mass of link {j} [m], at most {LC_MAX:g} L{j})", lc,
                    low=0.0, high=LC_MAX * length))
            object.__setattr__(self, "I" + j, check_real(
                f"I{j} (inertia of link {j} about its centre of mass [kg m^2])",
                getattr(self, "I" + j), low=0.0))
            # m > 0: the inertia about the joint, m lc^2 + I, is > 0 unless lc = I = 0 (tested
            # so, not by its value, which underflows for absurd but valid arms)
            if getattr(self, "lc" + j) == 0.0 and getattr(self, "I" + j) == 0.0:
                raise InputError(f"lc{j} = 0 needs I{j} > 0: link {j} must have inertia "
                                 f"about its joint (m{j} lc{j}^2 + I{j} > 0), got lc{j} = 0, "
                                 f"I{j} = 0")

    @property
    def coriolis_mode(self) -> int:
        """0 for ``"lagrange"``, 1 for ``"appendix"`` (the kernel's encoding)."""
        return 0 if self.coriolis == "lagrange" else 1

    @property
    def centres_of_mass(self) -> tuple[float, float]:
        """``(lc1, lc2)`` [m], ``None`` resolved to the link's end (``L1``, ``L2``)."""
        return (self.L1 if self.lc1 is None else self.lc1,
                self.L2 if self.lc2 is None else self.lc2)

    @property
    def is_point_mass(self) -> bool:
        """True for the paper's arm: each mass at its link's end, no link inertia."""
        lc1, lc2 = self.centres_of_mass
        return lc1 == self.L1 and lc2 == self.L2 and self.I1 == 0.0 and self.I2 == 0.0

    def base_parameters(self) -> BaseParameters:
        """``(a1, a2, a3, b1, b2)``, the arm's base parameters (:class:`BaseParameters`).

        ``a1 = m1 lc1^2 + I1 + m2 (L1^2 + lc2^2) + I2``, ``a2 = m2 L1 lc2``,
        ``a3 = m2 lc2^2 + I2`` [kg m^2], ``b1 = m1 lc1 + m2 L1``, ``b2 = m2 lc2`` [kg m];
        evaluated as :meth:`dynamics_constants` does (with ``g`` divided out: ``b`` exactly).
        """
        n1, n2, _, _ = self._moments()
        a1, a2, a3, _, _ = self.dynamics_constants()
        return BaseParameters(a1, a2, a3, n1 * self.L1, n2 * self.L2)

    def dynamics_constants(self) -> tuple[float, float, float, float, float]:
        r"""``(a1, a2, a3, g b1, g b2)``: the five numbers every formula of
        :mod:`twolink_gym.dynamics` takes (the kernels and the exported C too).

        With :math:`\rho_j = lc_j / L_j` they are evaluated as
        :math:`b_1 = (m_1\rho_1 + m_2) L_1`, :math:`b_2 = m_2\rho_2 L_2`,
        :math:`a_2 = (m_2\rho_2 L_1) L_2`,
        :math:`a_3 = (m_2\rho_2^2 L_2) L_2 + I_2`,
        :math:`a_1 = ((m_1\rho_1^2 + m_2) L_1) L_1 + a_3 + I_1` and
        :math:`g b_1 = ((m_1\rho_1 + m_2) g) L_1`, :math:`g b_2 = (m_2\rho_2 g) L_2` -- the
        textbook sums, to round-off, arranged so that for point masses (:math:`\rho = 1`,
        :math:`I = 0`, multiplications by 1 and additions of 0 being exact) each is the very
        product the point-mass formulas form (e.g. :math:`(m_1 + m_2) L_1 L_1 + m_2 L_2 L_2`):
        the paper's arm computes bit for bit what it did with those formulas.
        """
        n1, n2, w1, w2 = self._moments()
        L1, L2 = self.L1, self.L2
        a3 = w2 * L2 * L2 + self.I2
        a1 = w1 * L1 * L1 + a3 + self.I1
        a2 = n2 * L1 * L2
        return a1, a2, a3, n1 * self.g * L1, n2 * self.g * L2

    def _moments(self) -> tuple[float, float, float, float]:
        """``(m1 rho1 + m2, m2 rho2, m1 rho1^2 + m2, m2 rho2^2)`` with rho_j = lc_j / L_j."""
        lc1, lc2 = self.centres_of_mass
        r1, r2 = lc1 / self.L1, lc2 / self.L2
        return (self.m1 * r1 + self.m2, self.m2 * r2, self.m1 * r1 * r1 + self.m2,
                self.m2 * r2 * r2)

    def with_payload(self, payload: float) -> ArmParams:
        """The arm with a point mass ``payload`` [kg] at the tip, folded into link 2.

        ``m2' = m2 + mp``; a point-mass link 2 (``lc2`` None, ``I2 = 0``) stays one, else
        ``lc2' = (m2 lc2 + mp L2) / m2'`` and ``I2' = I2 + m2 (lc2 - lc2')^2 + mp (L2 -
        lc2')^2`` (parallel axes): the base parameters gain ``mp (L1^2 + L2^2)``, ``mp L1 L2``,
        ``mp L2^2``, ``mp L1``, ``mp L2``. ``payload`` must be >= 0.
        """
        mp = check_real("payload", payload, low=0.0)
        if mp == 0.0:
            return self
        m2 = self.m2 + mp
        if self.lc2 is None and self.I2 == 0.0:
            return dataclasses.replace(self, m2=m2)
        lc2 = self.centres_of_mass[1]
        c = (self.m2 * lc2 + mp * self.L2) / m2
        inertia = self.I2 + self.m2 * (lc2 - c) ** 2 + mp * (self.L2 - c) ** 2
        return dataclasses.replace(self, m2=m2, lc2=c, I2=inertia)  # c lies in [lc2, L2]

    @classmethod
    def from_base_parameters(cls, base: BaseParameters | tuple[float, ...], *, L1: float,
                             L2: float, m1: float, m2: float, g: float = 9.81,
                             coriolis: str = "lagrange", rtol: float = 1e-9) -> ArmParams:
        """The arm with base parameters ``base`` = (a1, a2, a3, b1, b2), the lengths [m] and the
        link masses [kg] given (the base parameters fix the centres of mass and inertias only
        once the masses are known: ``lc2 = b2 / m2``, ``I2 = a3 - m2 lc2^2``, ``lc1 = (b1 - m2
        L1) / m1``, ``I1 = a1 - a3 - m2 L1^2 - m1 lc1^2``).

        A rigid arm without perpendicular offsets has ``a2 = L1 b2``: ``InputError`` when
        ``base`` breaks that by more than ``rtol`` (relative), or when the masses make a
        centre of mass or an inertia out of range (e.g. a negative inertia: the masses are
        too large for these moments).
        """
        if len(base) != 5:
            raise InputError(f"base must be (a1, a2, a3, b1, b2), got {len(base)} values")
        a1, a2, a3, b1, b2 = (check_real(n, v) for n, v in zip(
            ("a1", "a2", "a3", "b1", "b2"), base, strict=True))
        L1 = check_real("L1", L1, low=0.0, low_open=True)
        m1 = check_real("m1", m1, low=0.0, low_open=True)
        m2 = check_real("m2", m2, low=0.0, low_open=True)
        if abs(a2 - L1 * b2) > rtol * max(abs(a2), abs(L1 * b2), 1e-300):
            raise InputError(f"base: a2 must equal L1 b2 for a rigid arm (centres of mass on "
                             f"the links' lines), got a2 = {a2!r}, L1 b2 = {L1 * b2!r}")
        lc2 = b2 / m2
        lc1 = (b1 - m2 * L1) / m1
        inertia2 = a3 - m2 * lc2 * lc2
        inertia1 = a1 - a3 - m2 * L1 * L1 - m1 * lc1 * lc1
        # a difference below zero by round-off (a point mass: I = 0) is 0
        tol = 1e-12 * max(abs(a1), abs(a3))
        inertia1 = 0.0 if -tol <= inertia1 < 0.0 else inertia1
        inertia2 = 0.0 if -tol <= inertia2 < 0.0 else inertia2
        return cls(L1=L1, L2=L2, m1=m1, m2=m2, g=g, coriolis=coriolis, lc1=lc1, lc2=lc2,
                   I1=inertia1, I2=inertia2)

    def replace(self, **changes: Any) -> ArmParams:
        """A copy with some fields changed (validated again; unknown names raise ValueError).

        A centre of mass left at ``None`` follows its link's length."""
        check_fields("ArmParams", changes, [f.name for f in dataclasses.fields(self)])
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class GainSet:
    """Base class of per-joint gain sets: validation, arrays, and JSON/TOML input-output.

    Subclasses list their fields; each is a scalar or a per-joint pair and must be finite and
    at least ``_lower`` (strictly above it when the name is in ``_strict``).
    """

    _lower: ClassVar[float] = 0.0
    _strict: ClassVar[tuple[str, ...]] = ()

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            pair = check_per_joint(
                f.name, v, low=self._lower, low_open=f.name in self._strict
            )
            object.__setattr__(self, f.name, pair[0] if pair[0] == pair[1] and np.ndim(v) == 0
                               else pair)

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """The gain names, in order."""
        return tuple(f.name for f in dataclasses.fields(cls))

    def per_joint(self, name: str) -> np.ndarray:
        """Gain ``name`` as an array of shape (2,)."""
        v = getattr(self, name)
        return np.broadcast_to(np.asarray(v, dtype=np.float64), (2,)).copy()

    def as_array(self) -> np.ndarray:
        """All gains as an array of shape (n_gains, 2), rows in :meth:`names` order."""
        return np.stack([self.per_joint(n) for n in self.names()])

    def to_dict(self) -> dict[str, float | list[float]]:
        """Plain data: scalars stay scalars, pairs become lists."""
        out: dict[str, float | list[float]] = {}
        for n in self.names():
            v = getattr(self, n)
            out[n] = list(v) if isinstance(v, tuple) else float(v)
        return out

    @classmethod
    def from_dict(cls: type[_G], data: dict[str, Any]) -> _G:
        """Inverse of :meth:`to_dict`; unknown keys raise ``ValueError``."""
        if not isinstance(data, dict):
            raise InputError(f"gains of {cls.__name__} must be a table {{name: value}}, got "
                             f"{type(data).__name__}")
        unknown = set(data) - set(cls.names())
        if unknown:
            raise InputError(
                f"unknown gain name(s) {sorted(map(str, unknown))} for {cls.__name__}; "
                f"allowed: {list(cls.names())}"
            )
        return cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in data.items()})

    def save(self, path: str | Path) -> None:
        """Write the gains to ``path``: TOML if it ends in ``.toml``, JSON otherwise.

        The write is atomic (a temporary file renamed over ``path``): a kill mid-write leaves
        the old file or none. The folder must exist (``ValueError`` otherwise).
        """
        path = Path(path)
        if path.suffix == ".toml":
            text = tomli_w.dumps(self.to_dict())
        else:
            text = json.dumps(self.to_dict(), indent=2) + "\n"
        try:
            atomic_write_text(path, text, name="gains file")
        except OSError as exc:  # e.g. a folder that takes no files (/proc, a read-only mount)
            raise InputError(f"gains file: cannot write {str(path)!r}: {exc.strerror or exc}") \
                from None

    @classmethod
    def load(cls: type[_G], path: str | Path, name: str = "gains file") -> _G:
        """Read gains written by :meth:`save` (TOML if the name ends in ``.toml``, else JSON).

        ``name`` is how messages refer to the file (``"--gains"`` on the command line). A
        missing or malformed file, NaN/inf, an unknown key, a string or a gain out of range
        raise ``ValueError`` starting with ``name`` and the path.
        """
        data = read_settings(path, name)
        try:
            check_finite_tree("gains", data)
            return cls.from_dict(data)
        except ValueError as exc:
            raise InputError(f"{name} {str(path)!r}: {exc}") from None

    def replace(self: _G, **changes: Any) -> _G:
        """A copy with some gains changed (validated again; unknown names raise ValueError)."""
        check_fields(type(self).__name__, changes, self.names())
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class Gains(GainSet):
    """Gains of NSMC / NCSMC (paper Eq. 6, 10, 11, 22), per joint.

    - ``k1`` [1/s^2] and ``k2`` [1/s]: the surface's integral terms, Eq. (6);
    - ``Kr`` [rad/s^2]: the switching gain of the reaching law, Eq. (11);
    - ``mu1`` [1/s^2] and ``mu2`` [1/s]: the compound term ``u_N = -mu1 e - mu2 de``, Eq. (22).

    Defaults are the paper's (section 5.3). ``k1``, ``k2`` and ``Kr`` must be > 0; ``mu1`` and
    ``mu2`` must be >= 0 (zero turns NCSMC into NSMC).

    Examples

    >>> import os, tempfile
    >>> from twolink_gym import Gains
    >>> g = Gains(mu2=(40.0, 60.0))                # the paper's, mu2 per joint
    >>> g.k1, g.mu2, g.as_array().shape            # as_array: (gains, joints)
    (580.0, (40.0, 60.0), (5, 2))
    >>> g.to_dict()
    {'k1': 580.0, 'k2': 50.0, 'Kr': 30.0, 'mu1': 40.0, 'mu2': [40.0, 60.0]}
    >>> path = os.path.join(tempfile.mkdtemp(), "gains.toml")
    >>> g.save(path)
    >>> Gains.load(path) == g
    True
    """

    _strict: ClassVar[tuple[str, ...]] = ("k1", "k2", "Kr")

    k1: PerJoint = 580.0
    k2: PerJoint = 50.0
    Kr: PerJoint = 30.0
    mu1: PerJoint = 40.0
    mu2: PerJoint = 40.0


