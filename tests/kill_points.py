"""`python tests/kill_points.py ARGS` runs `python -m warp_biped.train ARGS` with one pause point, where
tests/test_sigkill.py sends the process SIGKILL. Nothing of it is in the package: production code has no hooks.

Environment:
  KILL_AT       step:N      pause before the N-th env step of this process (inside a rollout)
                save:N:F    pause during the N-th checkpoint file write, with the fraction F of its bytes in the
                            temporary file (written by torch.save, cut there)
                replace:N   pause right after the N-th checkpoint file took its final name
  KILL_MARKER   the file written, naming the point, once the process pauses
  KILL_JOURNAL  each checkpoint file's name is appended to it once the file took its final name
"""

from __future__ import annotations

import io
import os
import runpy
import sys
import time
from pathlib import Path


def _pause(what: str) -> None:
    Path(os.environ["KILL_MARKER"]).write_text(what)
    while True:  # until the test's SIGKILL
        time.sleep(3600)


def _checkpoint_file(path) -> bool:
    return Path(os.fspath(path)).name.startswith(("model_", "resume_state_"))


def install() -> None:
    kind, *arg = os.environ.get("KILL_AT", "none").split(":")
    journal = os.environ.get("KILL_JOURNAL")
    counts = {"save": 0, "replace": 0, "step": 0}

    import torch

    real_save = torch.save

    def save(obj, f, *a, **k):
        if isinstance(f, (str, os.PathLike)) and _checkpoint_file(f):
            counts["save"] += 1
            if kind == "save" and counts["save"] == int(arg[0]):
                buf = io.BytesIO()
                real_save(obj, buf, *a, **k)
                data = buf.getvalue()
                with open(f, "wb") as out:
                    out.write(data[: int(len(data) * float(arg[1]))])
                _pause(f"save {Path(f).name}")
        return real_save(obj, f, *a, **k)

    torch.save = save
    real_replace = os.replace

    def replace(src, dst, *a, **k):
        real_replace(src, dst, *a, **k)
        if _checkpoint_file(dst):
            counts["replace"] += 1
            if journal:
                with open(journal, "a") as j:
                    j.write(Path(os.fspath(dst)).name + "\n")
            if kind == "replace" and counts["replace"] == int(arg[0]):
                _pause(f"replace {Path(os.fspath(dst)).name}")

    os.replace = replace
    if kind == "step":
        from warp_biped.env import BipedEnv

        real_step = BipedEnv.step

        def step(self, actions):
            counts["step"] += 1
            if counts["step"] == int(arg[0]):
                _pause(f"step {counts['step']}")
            return real_step(self, actions)

        BipedEnv.step = step


if __name__ == "__main__":
    install()
    sys.argv = ["warp_biped.train", *sys.argv[1:]]
    runpy.run_module("warp_biped.train", run_name="__main__", alter_sys=True)
