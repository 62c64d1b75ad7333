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
from typing import Any, ClassVar, TypeVar

import numpy as np

from .files import atomic_write_text, check_finite_tree, read_settings
from .validation import check_choice, check_fields, check_per_joint, check_real

__all__ = ["ArmParams", "Gains", "GainSet", "PerJoint"]

PerJoint = float | tuple[float, float]
"""A gain: a scalar (the same on both joints) or a per-joint pair (joint 1, joint 2)."""

_G = TypeVar("_G", bound="GainSet")


@dataclass(frozen=True)
class ArmParams:
    """Geometry and masses of the two-link arm (paper section 5.3, Appendix A).

    Point masses ``m1``, ``m2`` [kg] sit at the ends of links of length ``L1``, ``L2`` [m]; the
    arm moves in the vertical plane under gravity ``g`` [m/s^2]. Angles are measured from the
    upward vertical (docs/design.md §1), so ``q = 0`` is the arm straight up.

    ``coriolis`` selects the velocity-product vector: ``"lagrange"`` (default, the
    Euler-Lagrange result, energy-consistent) or ``"appendix"`` (the paper's Appendix A as
    printed, whose second row ``-m2 L1 L2 sin(q2) dq1 dq2`` is not energy-consistent).
    """

    L1: float = 0.320
    L2: float = 0.360
    m1: float = 0.386
    m2: float = 0.722
    g: float = 9.81
    coriolis: str = "lagrange"

    def __post_init__(self) -> None:
        for name in ("L1", "L2", "m1", "m2"):
            object.__setattr__(
                self, name, check_real(name, getattr(self, name), low=0.0, low_open=True)
            )
        object.__setattr__(self, "g", check_real("g", self.g, low=0.0))
        check_choice("coriolis", self.coriolis, ("lagrange", "appendix"))

    @property
    def coriolis_mode(self) -> int:
        """0 for ``"lagrange"``, 1 for ``"appendix"`` (the kernel's encoding)."""
        return 0 if self.coriolis == "lagrange" else 1

    def replace(self, **changes: Any) -> ArmParams:
        """A copy with some fields changed (validated again; unknown names raise ValueError)."""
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
            raise ValueError(f"gains of {cls.__name__} must be a table {{name: value}}, got "
                             f"{type(data).__name__}")
        unknown = set(data) - set(cls.names())
        if unknown:
            raise ValueError(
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
            import tomli_w

            text = tomli_w.dumps(self.to_dict())
        else:
            text = json.dumps(self.to_dict(), indent=2) + "\n"
        try:
            atomic_write_text(path, text, name="gains file")
        except OSError as exc:  # e.g. a folder that takes no files (/proc, a read-only mount)
            raise ValueError(f"gains file: cannot write {str(path)!r}: {exc.strerror or exc}") \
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
            raise ValueError(f"{name} {str(path)!r}: {exc}") from None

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


