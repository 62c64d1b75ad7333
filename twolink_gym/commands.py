"""The registry of ``twolink`` subcommands: plugins found through entry points.

Every subcommand, the simulator's own included, is a :class:`Command` named by an entry point of
the group ``twolink.commands`` in some installed distribution's metadata::

    [project.entry-points."twolink.commands"]
    tune = "tuning.cli:COMMAND"

so the simulator package imports nothing of ``tuning`` or ``agents`` (a package that adds a
command needs no change here), and loading a command imports only the module that defines it:
that module keeps its heavy imports (optuna, torch) inside its functions.

:func:`run_command` is the one error path of every subcommand:

- bad input, from argparse or an :class:`~twolink_gym.errors.InputError` of the library (the
  user's mistake: a value out of range, a file that is not what it should be): one line on
  stderr (after argparse's usage line for argparse's own errors and for :class:`UsageError`),
  exit code 2;
- a missing optional dependency of the command (:attr:`Command.requires`): one line naming the
  extra to install, exit code 2;
- a run that ended badly without bad input (:class:`CommandFailed`): one line, its exit code;
- an operating-system error on the way (a full disk, a folder that went away: ``OSError``):
  one line, exit code 1;
- Ctrl-C: one line, exit code 130 (the shell's code for SIGINT);
- anything else (a plain ``ValueError`` from numpy, an ``IndexError``, ...) is a defect of the
  library, not of the input: one line that says so and how to report it, exit code 70
  (``EX_SOFTWARE``); ``twolink --debug NAME ...`` prints the traceback instead.

Each :attr:`Command.run` returns the exit code of a run that went through (0, or 1 when, for
example, a simulated arm diverged). It receives the parsed flags with one attribute added,
``command_line``: the command as typed (``twolink train --steps 500``, quoted for a shell), for
the outputs that record how they were made.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from importlib.metadata import EntryPoint, entry_points

from .errors import InputError

__all__ = ["ENTRY_POINT_GROUP", "Command", "CommandFailed", "InputError", "UsageError",
           "available_commands", "load_command", "new_parser", "one_line", "run_command",
           "EXIT_BAD_INPUT", "EXIT_BUG", "EXIT_FAILED", "EXIT_INTERRUPTED", "REPORT_TO"]

ENTRY_POINT_GROUP = "twolink.commands"
"""The entry-point group that names the subcommands of ``twolink``."""

EXIT_BAD_INPUT = 2
"""Exit code of bad input (the user's to correct)."""
EXIT_FAILED = 1
"""Exit code of a run that ended badly through no bad input (:class:`CommandFailed`, OSError)."""
EXIT_BUG = 70
"""Exit code of a defect in the library (``EX_SOFTWARE`` of BSD's sysexits.h)."""
EXIT_INTERRUPTED = 130
"""Exit code of a run stopped by Ctrl-C (the shell's code for SIGINT)."""
REPORT_TO = "the project's issue tracker (CONTRIBUTING.md, \"Reporting a bug\")"
"""Where a defect is reported."""


class UsageError(InputError):
    """Flags that do not go together (a check argparse cannot make): printed after the usage
    line, exit code 2."""


class CommandFailed(Exception):
    """A run that ended badly through no bad input (e.g. every tuning trial failing): one line
    on stderr and exit code :attr:`exit_code` (default 1)."""

    exit_code: int = EXIT_FAILED


@dataclass(frozen=True)
class Command:
    """One subcommand of ``twolink``.

    ``name``: the word after ``twolink``; ``summary``: one line for ``twolink --help``;
    ``build_parser()``: its argparse parser (made with :func:`new_parser`); ``run(args)``: the
    run on parsed flags, returning the exit code; ``extra``: the pip extra of twolink-gym the
    command needs (``None``: none) and ``requires`` the top-level modules that extra installs,
    so that a missing one is reported as a missing extra instead of a traceback.
    """

    name: str
    summary: str
    build_parser: Callable[[], argparse.ArgumentParser]
    run: Callable[[argparse.Namespace], int]
    extra: str | None = None
    requires: tuple[str, ...] = ()


def new_parser(name: str, description: str, epilog: str | None = None
               ) -> argparse.ArgumentParser:
    """The parser of ``twolink NAME``: program name, description and epilog printed as written."""
    return argparse.ArgumentParser(prog=f"twolink {name}", description=description,
                                   epilog=epilog,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)


def one_line(exc: BaseException) -> str:
    """An exception's message on one line (TOML and database errors can span several)."""
    return " ".join(str(exc).split())


def available_commands() -> dict[str, EntryPoint]:
    """Command name -> its entry point, over every installed distribution (sorted by name).

    A name declared twice keeps the first distribution's (in the order Python finds them).
    """
    found: dict[str, EntryPoint] = {}
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        found.setdefault(ep.name, ep)
    return dict(sorted(found.items()))


def load_command(name: str) -> Command:
    """The :class:`Command` registered as ``name`` (:class:`InputError` if none is)."""
    eps = available_commands()
    if name not in eps:
        raise InputError(f"unknown command {name!r}; the commands are {sorted(eps)}")
    cmd = eps[name].load()
    if not isinstance(cmd, Command) or cmd.name != name:
        raise InputError(f"the entry point {eps[name].value!r} of command {name!r} is not a "
                         f"twolink_gym.commands.Command named {name!r}")
    return cmd


def _missing_extra(cmd: Command, exc: ModuleNotFoundError) -> bool:
    return bool(cmd.extra) and (exc.name or "").split(".")[0] in cmd.requires


def _report_bug(prog: str, exc: BaseException) -> None:
    print(f"{prog}: internal error: {type(exc).__name__}: {one_line(exc)}\n"
          f"{prog}: this is a bug in twolink-gym, not a problem with your input; please "
          f"report it to {REPORT_TO} with the command and the traceback that "
          f"`twolink --debug {prog.split()[-1]} ...` prints", file=sys.stderr)


def run_command(cmd: Command, argv: Sequence[str] | None = None, *,
                catch_interrupt: bool = True, debug: bool = False) -> int:
    """Parse ``argv`` with the command's parser and run it; return the exit code (module
    docstring: 2 for bad input, 130 when interrupted, 70 for a defect of the library). Never
    raises for those cases, except a Ctrl-C with ``catch_interrupt=False`` (in-process callers
    such as a notebook cell, which should stop), which is raised as ``KeyboardInterrupt``, and a
    defect with ``debug=True``, which is raised with its traceback."""
    prog = f"twolink {cmd.name}"
    argv = list(sys.argv[1:] if argv is None else argv)
    parser: argparse.ArgumentParser | None = None
    try:
        parser = cmd.build_parser()
        try:
            args = parser.parse_args(argv)
        except SystemExit as exc:  # --help (0) or a bad flag (2, argparse printed why)
            return exc.code if isinstance(exc.code, int) else EXIT_BAD_INPUT
        args.command_line = f"{prog} {shlex.join(argv)}"
        return int(cmd.run(args))
    except UsageError as exc:
        usage = parser.format_usage() if parser is not None else ""
        print(f"{usage}{prog}: error: {one_line(exc)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except InputError as exc:
        print(f"{prog}: error: {one_line(exc)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except CommandFailed as exc:
        print(f"{prog}: error: {one_line(exc)}", file=sys.stderr)
        return exc.exit_code
    except ModuleNotFoundError as exc:
        if not _missing_extra(cmd, exc):
            if debug:
                raise
            _report_bug(prog, exc)
            return EXIT_BUG
        print(f"{prog}: error: it needs the {cmd.extra} extra ({one_line(exc)}): pip install "
              f"\"twolink-gym[{cmd.extra}]\"", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        if not catch_interrupt:
            raise
        print(f"{prog}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except OSError as exc:  # the machine's, not the input's nor the library's: disk full, ...
        if debug:
            raise
        print(f"{prog}: error: {one_line(exc)}", file=sys.stderr)
        return EXIT_FAILED
    except Exception as exc:
        if debug:
            raise
        _report_bug(prog, exc)
        return EXIT_BUG
