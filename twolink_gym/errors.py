"""The project's error types: what the user got wrong, told apart from a bug.

:class:`InputError` is the one exception for bad input: an argument out of its range, a file
that cannot be read as what it should be, a setting that does not exist. It subclasses
:class:`ValueError`, so every public function keeps its documented contract (``ValueError``
naming the argument and its allowed range), while the ``twolink`` command's error path
(:func:`twolink_gym.commands.run_command`) can tell the user's mistake (one line, exit code 2)
from a defect of the library (any other exception: reported as a bug).

>>> issubclass(InputError, ValueError)
True
"""

from __future__ import annotations

__all__ = ["InputError"]


class InputError(ValueError):
    """Input the user can correct: the message names the argument (or file, flag, setting) and
    what it may be."""
