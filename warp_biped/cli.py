"""What the command-line entry points (train, eval, play, export) share: flag spellings, renamed flags, the
`--set KEY=VALUE` flag, and log output that stays plain text when redirected."""

from __future__ import annotations

import argparse
import contextlib
import io
import re
import sys

SET_METAVAR = "KEY=VALUE"


class _Renamed(argparse.Action):
    """An old flag spelling: the parse stops with one line naming the new flag (`hint` says what changed)."""

    def __init__(self, option_strings, dest, new: str = "", hint: str = "", **kw):
        kw.setdefault("nargs", "?")  # swallows the old flag's value, if it had one
        super().__init__(option_strings, dest=argparse.SUPPRESS, help=argparse.SUPPRESS, **kw)
        self.new, self.hint = new, hint

    def __call__(self, parser, namespace, values, option_string=None):
        parser.error(f"{option_string} is now {self.new}" + (f" ({self.hint})" if self.hint else ""))


def renamed(parser: argparse.ArgumentParser, old: str, new: str, hint: str = "", nargs="?") -> None:
    """`old` (hidden from --help) is refused with a line naming `new`."""
    parser.add_argument(old, action=_Renamed, new=new, hint=hint, nargs=nargs)


def bool_flag(parser: argparse.ArgumentParser, name: str, default: bool, help: str) -> None:
    """--NAME / --no_NAME (underscores, as every other flag is spelled); the dashed --no-NAME is a hidden alias."""
    dest = name.replace("-", "_")
    group = parser.add_mutually_exclusive_group()
    group.add_argument(f"--{name}", dest=dest, action="store_true", default=default,
                       help=f"{help} (default: {'on' if default else 'off'}; --no_{name} turns it off)")
    group.add_argument(f"--no_{name}", dest=dest, action="store_false", help=argparse.SUPPRESS)
    group.add_argument(f"--no-{name}", dest=dest, action="store_false", help=argparse.SUPPRESS)


def set_flag(parser: argparse.ArgumentParser, help: str) -> None:
    """The one `--set KEY=VALUE` flag (repeatable) of every CLI; the values land in `args.overrides`."""
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar=SET_METAVAR, help=help)
    renamed(parser, "--env_set", "--set env.FIELD=VALUE", "one flag per field, repeatable")


_ANSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")


class _PlainText(io.TextIOBase):
    """A text stream that writes through to `stream` with ANSI escape sequences removed."""

    def __init__(self, stream):
        self._stream = stream

    def write(self, s: str) -> int:
        self._stream.write(_ANSI.sub("", s))
        return len(s)

    def flush(self) -> None:
        self._stream.flush()

    def isatty(self) -> bool:
        return False

    def fileno(self) -> int:
        return self._stream.fileno()

    @property
    def encoding(self):
        return getattr(self._stream, "encoding", "utf-8")


@contextlib.contextmanager
def plain_stdout_when_redirected():
    """rsl-rl's iteration log is bold (ANSI codes), which a log file or a pipe shows as junk: off the terminal,
    sys.stdout drops them while the block runs. A terminal keeps them."""
    saved = sys.stdout
    if not saved.isatty():
        sys.stdout = _PlainText(saved)
    try:
        yield
    finally:
        sys.stdout = saved

