"""Build generated C with the system compiler and load it with ctypes.

:func:`find_compiler` finds ``cc`` (or another) on ``PATH``; :func:`build_shared` compiles
sources to a shared library and :func:`build_executable` to a program, with the documented
flags (:data:`BUILD_FLAGS`: C99, ``-O2``, no fused
multiply-add, so the C rounds as the simulator does); ``strict=True`` adds
:data:`STRICT_FLAGS` (warnings are errors). :class:`CController` calls an exported controller
(``twolink_controller.h``'s API) from Python, one ``twolink_state`` per instance.

A missing compiler, sources that do not compile and a library that does not load raise
``ValueError`` with the reason.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..errors import InputError

__all__ = ["BUILD_FLAGS", "STRICT_FLAGS", "CController", "build_executable", "build_shared",
           "find_compiler", "load_library"]

BUILD_FLAGS = ("-std=c99", "-O2", "-ffp-contract=off")
"""Flags of the documented build: C99, optimised, no fused multiply-add (so the C rounds as
the simulator does)."""

STRICT_FLAGS = ("-Wall", "-Wextra", "-Werror", "-pedantic")
"""Warnings the generated C is clean of, as errors."""


def find_compiler(compiler: str = "cc") -> str:
    """The full path of the C compiler ``compiler`` (a name looked up on ``PATH``, or a path).

    ``ValueError`` naming ``compiler`` when there is none.
    """
    if not isinstance(compiler, str) or not compiler:
        raise InputError(f"compiler must be a command name or path, got {compiler!r}")
    found = shutil.which(compiler)
    if found is None:
        raise InputError(f"compiler: no C compiler {compiler!r} found on PATH; install one "
                         "(e.g. gcc or clang, which provide cc) or pass compiler=<path>")
    return found


def _compile(kind: str, sources: Sequence[str | os.PathLike[str]], output: Path,
             include_dirs: Sequence[str | os.PathLike[str]], compiler: str, strict: bool,
             extra: Sequence[str]) -> Path:
    cc = find_compiler(compiler)
    srcs = [Path(s) for s in sources]
    if not srcs:
        raise InputError("sources must name at least one C file")
    for s in srcs:
        if not s.is_file():
            raise InputError(f"sources: {str(s)!r} is not a file")
    if not output.parent.is_dir():
        raise InputError(f"output: folder {str(output.parent)!r} does not exist")
    cmd = [cc, *BUILD_FLAGS, *(STRICT_FLAGS if strict else ()), *extra]
    cmd += [f"-I{d}" for d in include_dirs]
    cmd += ["-o", str(output), *map(str, srcs), "-lm"]
    try:
        res = subprocess.run(cmd, capture_output=True, text=True, check=False, timeout=300)
    except OSError as exc:
        raise InputError(f"compiler: cannot run {cc!r}: {exc.strerror or exc}") from None
    if res.returncode != 0:
        msg = " | ".join((res.stderr or res.stdout).strip().splitlines()[:8])
        raise InputError(f"sources: {kind} build failed ({' '.join(cmd)}): {msg}")
    return output


def _default_output(sources: Sequence[str | os.PathLike[str]], stem: str, suffix: str) -> Path:
    digest = hashlib.sha256()
    for s in sources:
        digest.update(Path(s).read_bytes())
    return Path(sources[0]).parent / f"{stem}-{digest.hexdigest()[:10]}{suffix}"


def build_shared(sources: Sequence[str | os.PathLike[str]],
                 output: str | os.PathLike[str] | None = None, *,
                 include_dirs: Sequence[str | os.PathLike[str]] = (), compiler: str = "cc",
                 strict: bool = False) -> Path:
    """Compile C ``sources`` into the shared library ``output`` and return its path.

    Default ``output``: ``libtwolink_controller-<hash of the sources>.so`` beside the first
    source (a process cannot load two different libraries from one path, so new code gets a
    new name). ``strict`` adds :data:`STRICT_FLAGS`.
    """
    srcs = list(sources)
    for s in srcs:
        if not Path(s).is_file():
            raise InputError(f"sources: {str(s)!r} is not a file")
    out = _default_output(srcs, "libtwolink_controller", ".so") if output is None \
        else Path(output)
    return _compile("shared-library", srcs, out, include_dirs, compiler, strict,
                    ("-fPIC", "-shared"))


def build_executable(sources: Sequence[str | os.PathLike[str]], output: str | os.PathLike[str],
                     *, include_dirs: Sequence[str | os.PathLike[str]] = (),
                     compiler: str = "cc", strict: bool = False,
                     extra_flags: Sequence[str] = ()) -> Path:
    """Compile and link C ``sources`` into the program ``output`` and return its path;
    ``extra_flags`` go after the documented ones (e.g. ``-fsanitize=address,undefined`` or
    ``-DNAME=VALUE``)."""
    if isinstance(extra_flags, str) or not all(isinstance(f, str) for f in extra_flags):
        raise InputError(f"extra_flags must be a list of compiler flags, got {extra_flags!r}")
    return _compile("program", list(sources), Path(output), include_dirs, compiler, strict,
                    tuple(extra_flags))


def load_library(path: str | os.PathLike[str]) -> ctypes.CDLL:
    """Load the shared library at ``path`` (``ValueError`` if it cannot be loaded)."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"path: {str(p)!r} is not a file")
    try:
        return ctypes.CDLL(str(p.resolve()))
    except OSError as exc:
        raise InputError(f"path: cannot load {str(p)!r}: {exc}") from None


_VP = ctypes.c_void_p


class CController:
    """An exported controller loaded from its shared library, with its own ``twolink_state``.

    ``library``: a path (loaded with :func:`load_library`) or a loaded ``ctypes.CDLL``; several
    instances may share one library (each has its own state). Arrays are of the export's real
    type (:attr:`dtype`: float64, or float32 for a ``float32`` export); inputs are converted.
    Units as the C API: rad, rad/s, rad/s^2, N m.
    """

    def __init__(self, library: str | os.PathLike[str] | ctypes.CDLL) -> None:
        lib = library if isinstance(library, ctypes.CDLL) else load_library(library)
        try:
            for name in ("twolink_state_size", "twolink_real_size"):
                getattr(lib, name).restype = ctypes.c_size_t
                getattr(lib, name).argtypes = []
            lib.twolink_init.argtypes = [_VP, _VP, _VP]
            lib.twolink_sense.argtypes = [_VP, _VP]
            lib.twolink_control.argtypes = [_VP, _VP, _VP, _VP, _VP]
            lib.twolink_control_residual.argtypes = [_VP, _VP, _VP, _VP, _VP, _VP]
            lib.twolink_fault.argtypes = [_VP]
            lib.twolink_fault.restype = ctypes.c_int
            lib.twolink_measured.argtypes = [_VP, _VP, _VP]
            lib.twolink_sliding.argtypes = [_VP, _VP]
            for name in ("twolink_init", "twolink_sense", "twolink_control",
                         "twolink_control_residual", "twolink_measured", "twolink_sliding"):
                getattr(lib, name).restype = None
        except AttributeError as exc:
            raise InputError(f"library: not an exported twolink controller ({exc})") from None
        self.lib = lib
        real = int(lib.twolink_real_size())
        if real not in (4, 8):
            raise InputError(f"library: twolink_real_size() = {real}, expected 4 or 8")
        self.dtype = np.dtype(np.float32 if real == 4 else np.float64)
        self.state_size = int(lib.twolink_state_size())
        # 8-byte aligned storage for the C struct, owned here
        self.state = np.zeros(-(-self.state_size // 8), dtype=np.float64)
        self._sp = self.state.ctypes.data
        self._buf = np.zeros((6, 2), dtype=self.dtype)
        self._p = [self._buf[i].ctypes.data for i in range(6)]

    def _arg(self, i: int, x: object) -> int:
        self._buf[i] = x  # converts (to float32 for a float32 export)
        return self._p[i]

    def init(self, q0: object, dq0: object) -> None:
        """``twolink_init``: the plant's start ``q0`` [rad], ``dq0`` [rad/s], each (2,)."""
        self.lib.twolink_init(self._sp, self._arg(0, q0), self._arg(1, dq0))

    def sense(self, q_sensed: object) -> None:
        """``twolink_sense``: one Hall sample [rad], (2,)."""
        self.lib.twolink_sense(self._sp, self._arg(0, q_sensed))

    def control(self, qd: object, dqd: object, ddqd: object,
                residual: object | None = None) -> np.ndarray:
        """``twolink_control`` (or ``twolink_control_residual`` with ``residual`` [N m]): the
        saturated torque [N m], a new (2,) array of :attr:`dtype`."""
        a, b, c = self._arg(0, qd), self._arg(1, dqd), self._arg(2, ddqd)
        if residual is None:
            self.lib.twolink_control(self._sp, a, b, c, self._p[4])
        else:
            self.lib.twolink_control_residual(self._sp, a, b, c, self._arg(3, residual),
                                              self._p[4])
        return self._buf[4].copy()

    @property
    def fault(self) -> bool:
        """``twolink_fault``: a non-finite command or state was caught (zero torque since)."""
        return bool(self.lib.twolink_fault(self._sp))

    def measured(self) -> tuple[np.ndarray, np.ndarray]:
        """``twolink_measured``: the sensed angle [rad] and velocity [rad/s] the law uses."""
        self.lib.twolink_measured(self._sp, self._p[4], self._p[5])
        return self._buf[4].copy(), self._buf[5].copy()

    def sliding(self) -> np.ndarray:
        """``twolink_sliding``: the last sliding variable (2,)."""
        self.lib.twolink_sliding(self._sp, self._p[4])
        return self._buf[4].copy()
