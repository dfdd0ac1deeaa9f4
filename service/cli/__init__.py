"""The ``mrpca`` command line: one module per command (``denoise``, ``eval``).

Every command module has ``NAME``, ``HELP``, ``add_arguments(parser)`` and ``run(args)
-> int``. Errors are reported here, in one place: an :class:`~mrpca.core.MRPCAError`
becomes one line ``mrpca: error: <message>`` on stderr and the error's exit code;
a usage error (an unknown option, a value of the wrong kind) is one such line too, with
the command's ``--help`` to see, and exits 2; Ctrl-C exits 130; anything unexpected
prints one line and suggests ``--debug``, which re-raises it with its traceback.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import warnings
from collections.abc import Sequence

from mrpca.core.errors import MRPCAError, MRPCAWarning

from . import demo, denoise, dismiss, jobs, result, serve, status, submit
from . import eval as evaluate

__all__ = ["COMMANDS", "build_parser", "main"]

COMMANDS = (denoise, evaluate, demo, serve, submit, jobs, status, result, dismiss)


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line, like every other error (the usage
    itself is what ``--help`` shows); its sub-parsers are of this class too."""

    def error(self, message: str):
        self.exit(2, f"mrpca: error: {' '.join(message.split())} (see: {self.prog} "
                     "--help)\n")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every command."""
    parser = _Parser(prog="mrpca", description="Moving Robust PCA point-cloud denoising.")
    parser.add_argument("--debug", action="store_true",
                        help="show the full traceback of unexpected errors")
    parser.add_argument("--version", action="version", version=f"mrpca {_version()}")
    # also accepted after the command; SUPPRESS keeps it from resetting the global one
    common = _Parser(add_help=False)
    common.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                        help="show the full traceback of unexpected errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for cmd in COMMANDS:
        p = sub.add_parser(cmd.NAME, help=cmd.HELP, description=cmd.HELP,
                           parents=[common])
        cmd.add_arguments(p)
        p.set_defaults(run=cmd.run, command_parser=p)
    return parser


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("mrpca")
    except PackageNotFoundError:  # pragma: no cover - run from a source tree
        return "(not installed)"


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    print(f"mrpca: warning: {_one_line(message) if isinstance(message, Warning) else message}",
          file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``mrpca`` command line; returns the exit status."""
    try:
        status = _main(argv)
        sys.stdout.flush()  # here, not at exit: a reader gone is caught below
        return status
    except BrokenPipeError:
        # the reader of stdout stopped early (`mrpca ... --json | head`): stop quietly,
        # as a command killed by SIGPIPE does, and let nothing write to the pipe again
        _stdout_gone()
        return 128 + signal.SIGPIPE


def _stdout_gone() -> None:
    """Point stdout at the null device (the interpreter's last flush writes nowhere)."""
    try:
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, sys.stdout.fileno())
        os.close(null)
    except (OSError, ValueError):  # no file descriptor (stdout replaced in-process)
        pass


def _resume_hint(args) -> str:
    """What an interrupted ``mrpca denoise --work-dir DIR`` keeps: the tile-stages done,
    which the same command reuses."""
    work = getattr(args, "work_dir", None)
    if args.command != "denoise" or work is None:
        return ""
    return f"; the stages done are kept in {work}: run the same command to resume"


def _main(argv: Sequence[str] | None) -> int:
    parser = build_parser()
    try:
        args, extra = parser.parse_known_args(argv)
        if extra:  # with the command's own usage line, not the top-level one
            args.command_parser.error(f"unrecognized arguments: {' '.join(extra)}")
    except SystemExit as exc:  # --help, --version (0) and usage errors (2)
        return int(exc.code or 0)
    with warnings.catch_warnings():
        warnings.simplefilter("always", MRPCAWarning)
        warnings.showwarning = _show_warning
        restore = _on_sigterm() if args.command != "serve" else None  # serve has its own
        try:
            return int(args.run(args) or 0)
        except MRPCAError as exc:
            print(f"mrpca: error: {_one_line(exc)}", file=sys.stderr)
            return exc.exit_code
        except Terminated:
            print(f"mrpca: terminated{_resume_hint(args)}", file=sys.stderr)
            return 128 + signal.SIGTERM
        except KeyboardInterrupt:
            print(f"mrpca: interrupted{_resume_hint(args)}", file=sys.stderr)
            return 130
        except BrokenPipeError:
            raise  # main's: stdout's reader is gone
        except Exception as exc:
            if args.debug:
                raise
            print(f"mrpca: error: unexpected {type(exc).__name__}: {_one_line(exc)} "
                  "(run with --debug for the traceback)", file=sys.stderr)
            return 1
        finally:
            if restore is not None:
                restore()


class Terminated(KeyboardInterrupt):
    """SIGTERM (a container stopping, a batch scheduler's time limit), raised where
    Ctrl-C's KeyboardInterrupt would be, so that the same clean-up runs: temporary work
    folders removed, the cluster closed, a --work-dir kept for a resume."""


def _on_sigterm():
    """Turn SIGTERM into :class:`Terminated` for one command; returns what puts the
    handler before it back (None off the main thread, where signals cannot be caught)."""
    def handler(signum, frame):
        raise Terminated()

    before = signal.getsignal(signal.SIGTERM)
    try:
        signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread (the CLI called from a thread)
        return None
    return lambda: signal.signal(signal.SIGTERM, signal.SIG_DFL if before is None
                                 else before)
