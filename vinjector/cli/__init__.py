"""The ``vinjector`` command line: one module per subcommand (cantools' layout).

Each module in ``SUBCOMMANDS`` defines ``add_subparser(subparsers)`` that registers its
parser with ``func=run``; ``run(args)`` returns the exit status.

Exit status: 0 done, 1 a check failed (validate, replay --verify, scenario check/run, report
--validate), 2 bad input (one line on stderr naming the value and what was expected), 70
(``EX_SOFTWARE``) an internal error: an exception that bad input should never cause, i.e.
a bug. It is shown in one line too, with how to get the traceback
(``VINJECTOR_TRACEBACK=1``), so that it is visible and reportable without hiding the cause.
141, silently, when the reader of standard output has closed it (``vinjector ... | head``),
as a tool killed by SIGPIPE.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

EXIT_BAD_INPUT = 2
# As a tool killed by SIGPIPE (128 + 13): what a shell pipeline expects of `cmd | head`.
EXIT_STDOUT_CLOSED = 141
EXIT_INTERNAL_ERROR = 70  # sysexits.h EX_SOFTWARE

SUBCOMMANDS = [
    "shot",
    "injectors",
    "validate",
    "calibrate",
    "sensitivity",
    "map",
    "sweep",
    "serve",
    "replay",
    "report",
    "scenario",
]


class OneLineParser(argparse.ArgumentParser):
    """Usage errors in one line (and exit status 2): what was wrong, not the whole usage."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")

    def _get_value(self, action, arg_string):
        # argparse replaces a type function's ValueError by "invalid <function> value";
        # ours name the value and what was expected, so pass their words on.
        try:
            return super()._get_value(action, arg_string)
        except argparse.ArgumentError:
            type_func = self._registry_get("type", action.type, action.type)
            if type_func in (int, float, str) or not callable(type_func):
                raise       # argparse's own words are clear for these
            try:
                type_func(arg_string)
            except (ValueError, argparse.ArgumentTypeError) as exc:
                if str(exc):
                    raise argparse.ArgumentError(action, str(exc)) from None
            raise


def build_parser() -> argparse.ArgumentParser:
    from vinjector import __version__

    parser = OneLineParser(
        prog="vinjector",
        description="A virtual common-rail diesel injector on CAN for testing ECU software.",
    )
    parser.add_argument("--version", action="version", version=f"vinjector {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    subparsers.required = True
    for name in SUBCOMMANDS:
        try:
            module = importlib.import_module(f"vinjector.cli.{name}")
        except ModuleNotFoundError as exc:
            # Only a subcommand module that is not written yet may be absent.
            if exc.name != f"vinjector.cli.{name}":
                raise
            continue
        module.add_subparser(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except BrokenPipeError as exc:
        if _stdout_gone():
            return EXIT_STDOUT_CLOSED  # `vinjector map | head`: the reader had enough
        print(f"vinjector {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (ValueError, OSError) as exc:
        print(f"vinjector {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        return 130
    except Exception as exc:  # noqa: BLE001 - a bug: shown in one line, never swallowed
        if os.environ.get("VINJECTOR_TRACEBACK"):
            raise
        print(f"vinjector {args.command}: internal error (a bug, not your input): "
              f"{type(exc).__name__}: {_one_line(exc)}; please report it with the command "
              "line; VINJECTOR_TRACEBACK=1 shows the traceback", file=sys.stderr)
        return EXIT_INTERNAL_ERROR


def _stdout_gone() -> bool:
    """Whether our standard output's reader has closed it. If so, it is pointed at
    /dev/null, so that the interpreter's own flush at exit does not fail a second time."""
    import select

    try:
        fd = sys.stdout.fileno()
        poll = select.poll()
        poll.register(fd, select.POLLOUT)
        gone = any(events & select.POLLERR for _fd, events in poll.poll(0))
    except (AttributeError, OSError, ValueError):  # no poll here, or no real stdout
        return False
    if gone:
        os.dup2(os.open(os.devnull, os.O_WRONLY), fd)
    return gone


def _one_line(exc: BaseException) -> str:
    # One line, printable: a message may quote a hostile file's bytes.
    text = "".join(c if c.isprintable() else "?" for c in " ".join(str(exc).split()))
    return text if len(text) <= 400 else text[:397] + "..."


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
