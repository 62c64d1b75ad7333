"""The C tests' one precondition: the system's ``cc``.

``require_compiler()`` at a test module's top skips the module on a machine without a C
compiler, and fails it in CI (``CI`` set: CI machines have ``cc``, so its absence is a failure
there), as the browser and PostgreSQL tests do for their programs.
"""

from __future__ import annotations

import os

import pytest

from twolink_gym.export import find_compiler


def require_compiler() -> None:
    try:
        find_compiler()
    except ValueError:  # pragma: no cover - a machine without a C compiler
        if os.environ.get("CI"):
            raise
        pytest.skip("no C compiler (cc) on PATH", allow_module_level=True)
