"""Shared by the console scripts: one-line errors, argument checks, the entry-point wrapper."""
from __future__ import annotations

import sys
from typing import Callable

import typer

from .errors import UserError

EXIT_USAGE = 2


def fail(prog: str, message: str, code: int = EXIT_USAGE) -> None:
    """Print ``prog: error: message`` on one line to stderr and exit with ``code``."""
    print(f"{prog}: error: {message}", file=sys.stderr)
    raise SystemExit(code)


def check_positive(prog: str, options: dict[str, int]) -> None:
    """Fail on the first ``{"--name": value}`` that is not a positive integer."""
    for name, value in options.items():
        if value <= 0:
            fail(prog, f"{name} must be a positive integer, got {value}")


def check_choice(prog: str, option: str, value: str, choices: tuple[str, ...]) -> None:
    if value not in choices:
        fail(prog, f"unknown {option} {value!r}; expected one of {', '.join(choices)}")


def run_app(app: typer.Typer, prog: str, setup: Callable[[], None] | None = None) -> Callable[[], None]:
    """A console-script entry point for ``app``: usage errors, UserErrors and interrupts become one line."""

    def main() -> None:
        if setup is not None:
            setup()
        try:
            code = app(prog_name=prog, standalone_mode=False)  # returns the code of typer.Exit
        except typer.Exit as e:
            raise SystemExit(e.exit_code) from None
        except UserError as e:
            fail(prog, str(e))
        except (typer.Abort, KeyboardInterrupt):
            fail(prog, "interrupted; the same command again resumes where it stopped", 130)
        except Exception as e:
            # Usage errors of the click that typer uses (vendored or not): exit code 2 and a message.
            if getattr(e, "exit_code", None) == EXIT_USAGE and hasattr(e, "format_message"):
                lines = e.format_message().strip().splitlines()
                if not lines:  # no arguments at all: the help text is already shown
                    raise SystemExit(EXIT_USAGE) from None
                fail(prog, lines[0])
            raise
        if isinstance(code, int) and code:
            raise SystemExit(code)

    return main
