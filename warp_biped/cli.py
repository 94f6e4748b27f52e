"""What the command-line entry points (train, eval, play, export) share: flag spellings, renamed flags, the
`--set KEY=VALUE` flag, and log output that stays plain text when redirected."""

from __future__ import annotations

import argparse
import contextlib
import io
import re
import shlex
import sys

SET_METAVAR = "KEY=VALUE"

#: train --task: the training task, and the EnvCfg.terrain it trains on ("plane" is always MuJoCo's ground plane;
#: "flat" as a terrain is a flat tile of the terrain mesh, as eval and play name it)
TASK_TERRAIN = {"flat": "plane", "rough": "rough"}


class _Renamed(argparse.Action):
    """An old flag spelling: the parse stops with one line naming the new flag (`hint` says what changed)."""

    def __init__(self, option_strings, dest, new: str = "", hint: str = "", **kw):
        super().__init__(option_strings, dest=argparse.SUPPRESS, help=argparse.SUPPRESS, **kw)
        self.new, self.hint = new, hint

    def __call__(self, parser, namespace, values, option_string=None):
        parser.error(f"{option_string} is now {self.new}" + (f" ({self.hint})" if self.hint else ""))


def renamed(parser: argparse.ArgumentParser, old: str, new: str, hint: str = "", nargs="?") -> None:
    """`old` (hidden from --help) is refused with a line naming `new`; nargs "?" swallows the old flag's value."""
    parser.add_argument(old, action=_Renamed, new=new, hint=hint, nargs=nargs)


def bool_flag(parser: argparse.ArgumentParser, name: str, default: bool, help: str) -> None:
    """--NAME / --no_NAME (underscores, as every other flag is spelled); the dashed --no-NAME is a hidden alias."""
    dest = name.replace("-", "_")  # (the last of them given wins, as with argparse.BooleanOptionalAction)
    parser.add_argument(f"--{name}", dest=dest, action="store_true", default=default,
                        help=f"{help} (default: {'on' if default else 'off'}; --no_{name} turns it off)")
    parser.add_argument(f"--no_{name}", f"--no-{name}", dest=dest, action="store_false", help=argparse.SUPPRESS)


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
    sys.stdout drops them while the block (or the decorated function) runs. A terminal keeps them."""
    saved = sys.stdout
    if not saved.isatty():
        sys.stdout = _PlainText(saved)
    try:
        yield
    finally:
        sys.stdout = saved


# ---------------------------------------------------------------------------------------------------- train
def terrain_alias(value: str) -> str:
    """The old --terrain flag: plane and rough (EnvCfg.terrain's names) pick the task; 'flat' is refused, since as a
    terrain it names the flat mesh tile (eval's), not the ground plane the flat task trains on."""
    if value in TASK_TERRAIN.values():
        return next(task for task, terrain in TASK_TERRAIN.items() if terrain == value)
    raise argparse.ArgumentTypeError(f"{value!r}: the flag is --task now: --task flat (the ground plane, "
                                     "EnvCfg.terrain 'plane') or --task rough (the terrain curriculum)")


def _shipped_teacher() -> str:
    """The shipped teacher's path as a pasted command finds it: relative from a checkout's root, else absolute."""
    from pathlib import Path

    from warp_biped.paths import POLICIES_DIR

    path = (POLICIES_DIR / "teacher_policy.pt").resolve()
    try:
        return str(path.relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def closing_lines(args: argparse.Namespace, runner, env, tc, log_dir) -> list[str]:
    """A finished run's last words before 'done': for a teacher trained from scratch on the CPU, what its policy
    can do (its episodes' length) and the ways to a walking one; for every run, the command that evaluates it."""
    lines = []
    if str(env.device) == "cpu" and tc.stage == "teacher" and not args.init_from and not args.resume:
        lengths = list(runner.logger.lenbuffer)
        if lengths:
            mean = sum(lengths) / len(lengths)
            lines.append(f"its last episodes lasted {mean:.0f} policy steps on average, of "
                         f"{env.cfg.max_episode_length}: a CPU run from scratch shows the pipeline learning; a "
                         "walking policy (the whole episode at its command) needs far more env steps")
        lines.append("for a walking policy: the GPU pipeline (README, 'Training pipeline'; --device cuda), or the "
                     f"shipped teacher continued here: python -m warp_biped.train --device {args.device} --task rough "
                     f"--init_from {shlex.quote(_shipped_teacher())}")
    from warp_biped import checkpoints

    try:
        newest = checkpoints.newest_checkpoint(log_dir)
    except (FileNotFoundError, ValueError):
        return lines
    ck = shlex.quote(str(newest))
    lines.append(f"evaluate it: python -m warp_biped.eval --checkpoint {ck} --device {args.device}")
    return lines


def interrupted_line(runner, log_dir, device: str, k: int) -> str:
    """What a stopped run says: its newest checkpoint and the command that continues it."""
    from warp_biped import checkpoints

    try:
        newest = checkpoints.newest_checkpoint(log_dir).name
        where = f"newest checkpoint {newest}; continue with: {checkpoints.resume_command(log_dir, device, k)}"
    except (FileNotFoundError, ValueError):
        where = "no checkpoint written yet"
    return f"at iteration {runner.current_learning_iteration}: {where}"


def defaults_help(key: str) -> str:
    """ "default: 64 on the CPU, 4096 on CUDA": a device default of learning.config, as --help shows it."""
    from warp_biped.learning.config import device_defaults

    cpu, cuda = device_defaults("cpu")[key], device_defaults("cuda")[key]
    return f"default: {cpu} on the CPU, {cuda} on CUDA"
