"""The training checkpoint format, in one place: its fields, how it is written, read, checked and resumed.

A run folder (``logs/<experiment>/<timestamp>_<stage>[_<name>]/``) holds, for each saved iteration ``it``:

* ``model_<it>.pt``: what eval, play and export read, and all a resume needs. rsl-rl's entries (teacher and
  finetune: ``actor_state_dict``, ``critic_state_dict``, ``optimizer_state_dict``; student: ``student_state_dict``,
  ``teacher_state_dict``, ``optimizer_state_dict``; ``iter``, the iteration just finished; ``infos``), AMPPPO's
  (``discriminator_state_dict``, ``discriminator_optimizer_state_dict``, ``ppo_updates_done``,
  ``adaptation_state_dict``), ``warp_biped`` (``stage``, ``env_cfg``, ``train_cfg``, ``format`` = FORMAT, and where
  the run came from: ``resumed_from``, ``init_from``, ``finetune_from``, ``resume_overrides``, ``distributed``), and
  ``resume_state`` / ``resume_state_id``: the name of its resume state file and the token that file repeats.
* ``resume_state_<it>.pt``: what makes a resume exact: ``env_state``, ``torch_rng``, ``amp_replay_buffer``,
  ``logger_state`` (rsl-rl's episode statistics and step counters), every rank's in ``rank_states`` for a
  distributed run, with ``iter`` and ``id``. Only the newest ``TrainCfg.keep_resume_states`` are kept: a model whose
  state was pruned resumes with fresh episodes and an empty replay buffer.

Writing survives SIGKILL at any instant. Each file goes to ``<name>.tmp.<pid>`` in its folder, is flushed to disk
and renamed over its final name, so a reader sees the old file or the new one, never part of one. The resume state
is written first, its model second, older states are pruned last. A kill therefore leaves the previous pair whole,
plus at most a temporary file (no reader looks at it; the next resume of the folder removes it) or a state whose
model was not written yet (rewritten when the run gets there again). :func:`newest_checkpoint` is the highest
iteration whose model reads and whose resume state, if present, is its own.
"""

from __future__ import annotations

import os
import re
import shlex
import uuid
import warnings
from pathlib import Path

#: version of the layout above; a file of a higher one was written by a newer warp_biped
FORMAT = 1
MODEL_PREFIX = "model_"
RESUME_STATE_PREFIX = "resume_state_"
_MODEL_NAME = re.compile(r"model_(\d+)\.pt")
_TEMP_NAME = re.compile(r".+\.tmp\.(\d+)")
#: a resume state's entries (merged into the checkpoint by read_checkpoint(resume_state=True)), and the model's
#: link to its state file: what tools/slim_checkpoint.py drops
RESUME_ENTRIES = ("env_state", "torch_rng", "amp_replay_buffer", "rank_states", "logger_state")
STATE_LINK = ("resume_state", "resume_state_id")
#: what `train --resume` needs of a checkpoint, per stage (a policy-only or `slim --weights` file lacks some)
RESUME_NEEDS = {
    "teacher": ("actor_state_dict", "critic_state_dict", "optimizer_state_dict"),
    "finetune": ("actor_state_dict", "critic_state_dict", "optimizer_state_dict"),
    "student": ("student_state_dict", "teacher_state_dict", "optimizer_state_dict"),
}
AMP_NEEDS = ("discriminator_state_dict", "discriminator_optimizer_state_dict")
EXPECTED = ("a warp_biped checkpoint (model_<it>.pt of python -m warp_biped.train, a tools/slim_checkpoint.py "
            "file, or a shipped policy)")


# ---------------------------------------------------------------------------- writing
def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)  # the rename itself reaches the disk
    except OSError:
        pass
    finally:
        os.close(fd)


def _atomic_write(path: str | Path, write) -> None:
    """`write(tmp_path)` fills a temporary file beside `path`, which then replaces `path` in one rename."""
    path = Path(path)
    tmp = path.with_name(f"{path.name}.tmp.{os.getpid()}")
    try:
        write(tmp)
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)  # on disk before the name points at it: a machine crash, not only a kill, keeps the file
        finally:
            os.close(fd)
        os.replace(tmp, path)  # atomic on POSIX
    except BaseException:  # an interrupt mid-save (a time limit's SIGINT): no half-written temporary stays
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


def atomic_save(obj, path: str | Path) -> None:
    """torch.save, atomically (see the module docstring)."""
    import torch

    _atomic_write(path, lambda tmp: torch.save(obj, str(tmp)))


def atomic_write_text(path: str | Path, text: str) -> None:
    _atomic_write(path, lambda tmp: Path(tmp).write_text(text))


def save_checkpoint(path: str | Path, saved: dict, state: dict, keep_resume_states: int) -> None:
    """Writes model file `path` (`saved`, which holds ``iter``) and its resume state `state`, in the order that
    leaves a whole pair after a kill at any point, then prunes older states (keep the newest `keep_resume_states`,
    0: all)."""
    path = Path(path)
    it = saved["iter"]
    token = uuid.uuid4().hex  # tells this write's state from one a later run left under the same name
    state_path = path.with_name(f"{RESUME_STATE_PREFIX}{it}.pt")
    atomic_save({**state, "iter": it, "id": token}, state_path)  # first: a model never names a missing state
    atomic_save({**saved, "resume_state": state_path.name, "resume_state_id": token}, path)
    prune_resume_states(state_path, keep_resume_states)


def prune_resume_states(newest: Path, keep: int) -> None:
    """Removes all but the `keep` most recently written resume states of the run folder (0: keep all). By write
    time, not iteration: a run resumed from an older checkpoint writes lower iterations than ones it abandoned."""
    if keep <= 0:
        return
    others = [p for p in newest.parent.glob(f"{RESUME_STATE_PREFIX}*.pt") if p != newest]
    others.sort(key=lambda p: p.stat().st_mtime_ns, reverse=True)
    for p in others[keep - 1:]:
        p.unlink(missing_ok=True)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def remove_stale_temporaries(folder: str | Path) -> list[Path]:
    """Deletes the temporary files (``<name>.tmp.<pid>``) that writers killed mid-write left in `folder`; those of
    a live process on this host stay. Returns what it removed."""
    removed = []
    for p in Path(folder).iterdir():
        m = _TEMP_NAME.fullmatch(p.name)
        if m and p.is_file() and (int(m.group(1)) == os.getpid() or not _pid_alive(int(m.group(1)))):
            p.unlink(missing_ok=True)
            removed.append(p)
    return removed


# ---------------------------------------------------------------------------- resume-state pieces
def rng_state(device: str | None = None) -> dict:
    """torch's RNG state: the CPU generator's and, with CUDA, every device's (or only `device`'s: a rank's)."""
    import torch

    s = {"cpu": torch.get_rng_state()}
    if device is None:
        if torch.cuda.is_available():
            s["cuda"] = torch.cuda.get_rng_state_all()
    elif str(device).startswith("cuda"):
        s["cuda_device"] = torch.cuda.get_rng_state(device)
    return s


def set_rng_state(s: dict, device: str | None = None) -> None:
    """Restores rng_state's dict; CUDA parts are skipped on a machine without CUDA (a GPU run resumed on a CPU)."""
    import torch

    torch.set_rng_state(s["cpu"])
    if not torch.cuda.is_available():
        return
    if "cuda" in s and device is None:
        torch.cuda.set_rng_state_all(s["cuda"])
    elif "cuda_device" in s and str(device).startswith("cuda"):
        torch.cuda.set_rng_state(s["cuda_device"], device)


def logger_state(logger) -> dict:
    """rsl-rl Logger's running statistics (the last 100 episodes' returns and lengths, the unfinished episodes'
    sums, the step and time counters): restored, a resumed run logs what the uninterrupted one would have."""
    if hasattr(logger, "flush_episodes"):  # warp_biped.rollout_checks keeps finished episodes on the device
        logger.flush_episodes()
    return {
        "rewbuffer": list(logger.rewbuffer),
        "lenbuffer": list(logger.lenbuffer),
        "cur_reward_sum": logger.cur_reward_sum.detach().cpu().clone(),
        "cur_episode_length": logger.cur_episode_length.detach().cpu().clone(),
        "tot_timesteps": int(logger.tot_timesteps),
        "tot_time": float(logger.tot_time),
    }


def load_logger_state(logger, s: dict) -> None:
    n = logger.cur_reward_sum.shape
    if tuple(s["cur_reward_sum"].shape) != tuple(n):
        raise ValueError(f"logger state for {tuple(s['cur_reward_sum'].shape)} envs, this run has {tuple(n)}")
    for name in ("rewbuffer", "lenbuffer"):
        buf = getattr(logger, name)
        buf.clear()
        buf.extend(s[name])
    logger.cur_reward_sum.copy_(s["cur_reward_sum"])
    logger.cur_episode_length.copy_(s["cur_episode_length"])
    logger.tot_timesteps = int(s["tot_timesteps"])
    logger.tot_time = float(s["tot_time"])


# ---------------------------------------------------------------------------- reading and checking
def one_line(e: BaseException, limit: int = 160) -> str:
    """An exception's message as one line: whitespace folded, up to its first sentence's end, at most `limit`."""
    msg = " ".join(str(e).split()) or type(e).__name__
    msg = msg.split(". ")[0]
    return msg if len(msg) <= limit else msg[: limit - 3] + "..."


def _newest_in(folder: Path) -> str:
    try:
        return f" (its newest checkpoint: {newest_checkpoint(folder)})"
    except (FileNotFoundError, ValueError):
        return ""


def _load(p: Path, map_location, what: str, mmap: bool = False):
    import torch

    if not p.exists():
        raise FileNotFoundError(f"{what} {str(p)!r} does not exist; expected {EXPECTED}")
    if p.is_dir():
        raise ValueError(f"{what} {str(p)!r} is a folder; expected a checkpoint file{_newest_in(p)}, e.g. "
                         "logs/<experiment>/<run>/model_<it>.pt")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # torch.load's note that it hands a TorchScript file to torch.jit.load
            return torch.load(p, map_location=map_location, weights_only=False, mmap=mmap)
    except Exception as e:
        with open(p, "rb") as f:
            head = f.read(4)
        # torch.save writes a zip archive (legacy files: a pickle); a cut-off copy keeps the start, not the end
        torch_like = head == b"PK\x03\x04" or head[:1] == b"\x80"
        kind = "a damaged or truncated torch file" if torch_like else "not a torch file"
        raise ValueError(f"{what} {str(p)!r} could not be read: {kind} ({one_line(e)}); expected {EXPECTED}") from e


def _foreign(ck, p: Path) -> str | None:
    """What `ck` is when it is not a warp_biped checkpoint, else None."""
    import torch

    if isinstance(ck, torch.jit.ScriptModule):
        return "a TorchScript module (an exported policy, as python -m warp_biped.export writes)"
    if not isinstance(ck, dict):
        return f"a pickled {type(ck).__name__}, not a checkpoint dict"
    if "warp_biped" not in ck:
        if "model_state_dict" in ck:
            return ("a plain rsl-rl checkpoint (model_state_dict, optimizer_state_dict, iter, infos) without the "
                    "env and training configs warp_biped stores")
        if any(k in ck for k in ("actor_state_dict", "student_state_dict")):
            return "an rsl-rl checkpoint without the env and training configs warp_biped stores"
        if "env_state" in ck and "iter" in ck:
            return (f"a resume state (env state, RNG, replay buffer), not a checkpoint; its model is "
                    f"{MODEL_PREFIX}{ck['iter']}.pt beside it")
        return f"a dict of {', '.join(map(str, list(ck)[:6]))}{', ...' if len(ck) > 6 else ''}, not a checkpoint"
    if "actor_state_dict" not in ck and "student_state_dict" not in ck:
        return "warp_biped metadata without a policy's weights (actor_state_dict or student_state_dict)"
    return None


def check_meta(ck: dict, p: Path, what: str = "checkpoint") -> None:
    """The ``warp_biped`` entry: a known format and stage, both configs."""
    from warp_biped.learning.config import STAGES

    meta = ck["warp_biped"]
    head = f"{what} {str(p)!r}"
    if not isinstance(meta, dict):
        raise ValueError(f"{head} has a warp_biped entry of type {type(meta).__name__}; expected {EXPECTED}")
    fmt = meta.get("format")
    if isinstance(fmt, bool) or not isinstance(fmt, int) or fmt < 1:
        raise ValueError(f"{head} has checkpoint format {fmt!r}, an older or foreign layout; this version reads "
                         f"format 1 to {FORMAT}")
    if fmt > FORMAT:
        raise ValueError(f"{head} was written by a newer warp_biped (checkpoint format {fmt}; this version reads up "
                         f"to {FORMAT}): update this checkout")
    if meta.get("stage") not in STAGES:
        raise ValueError(f"{head}: unknown stage {meta.get('stage')!r}; expected one of {', '.join(STAGES)}")
    for name in ("env_cfg", "train_cfg"):
        if not isinstance(meta.get(name), dict):
            raise ValueError(f"{head} lacks its {name} (the {name[:-4]} config it was trained with); expected "
                             f"{EXPECTED}")


def read_checkpoint(path: str | Path, map_location="cpu", resume_state: bool = False,
                    what: str = "checkpoint") -> dict:
    """Loads a warp_biped checkpoint; errors are one line naming `what` (a CLI flag, or "checkpoint"), the path and
    what was expected. resume_state: also merges in its resume_state_<it>.pt (env state, RNG, AMP replay buffer,
    logger statistics, per-rank states) when that file is still there."""
    p = Path(path)
    ck = _load(p, map_location, what)
    foreign = _foreign(ck, p)
    if foreign:
        # "not a warp_biped training checkpoint": the phrase callers and users grep for
        raise ValueError(f"{what} {str(p)!r} is not a warp_biped training checkpoint: it is {foreign}; expected "
                         f"{EXPECTED}")
    check_meta(ck, p, what)
    if resume_state and "resume_state" in ck:
        sp = p.with_name(ck["resume_state"])
        if sp.is_file():
            st = _load(sp, map_location, "resume state")
            if not isinstance(st, dict) or st.get("iter") != ck.get("iter"):
                got = st.get("iter") if isinstance(st, dict) else type(st).__name__
                raise ValueError(
                    f"resume state {str(sp)!r} is from iteration {got}, not {ck.get('iter')} of {str(p)!r}"
                )
            if "resume_state_id" in ck and st.get("id") != ck["resume_state_id"]:
                raise ValueError(
                    f"resume state {str(sp)!r} is another write of iteration {ck['iter']} than {str(p)!r} (a later "
                    "run rewrote it and stopped before its model): resume from another checkpoint, or delete that "
                    "file to resume this one with fresh episodes"
                )
            ck.update({k: v for k, v in st.items() if k not in ("iter", "id")})
    return ck


def read_stage_checkpoint(path: str | Path, flag: str, stage: str = "teacher", needs: tuple[str, ...] = ()) -> dict:
    """read_checkpoint of a `stage` checkpoint holding the entries `needs`; `flag` names the CLI option in errors."""
    ck = read_checkpoint(path, what=flag)
    got = ck["warp_biped"].get("stage")
    if got != stage:
        raise ValueError(f"{flag} {str(path)!r} is a {got} checkpoint, not a {stage}'s")
    missing = [k for k in needs if k not in ck]
    if missing:
        raise ValueError(
            f"{flag} {str(path)!r} has no {' or '.join(missing)}: it is a policy-only checkpoint (a shipped or "
            "slim --policy one); this needs the training checkpoint (model_<it>.pt, or tools/slim_checkpoint.py "
            "without --policy)"
        )
    return ck


def read_resume_checkpoint(path: str | Path, map_location="cpu") -> dict:
    """What `train --resume` loads: a checkpoint with every network and optimizer of its stage, and its resume
    state when there is one."""
    ck = read_checkpoint(path, map_location=map_location, resume_state=True, what="--resume checkpoint")
    meta = ck["warp_biped"]
    needs = RESUME_NEEDS[meta["stage"]]
    if meta["stage"] != "student" and meta["train_cfg"].get("amp_enabled", True):
        needs = needs + AMP_NEEDS
    missing = [k for k in needs if k not in ck]
    if missing:
        if "optimizer_state_dict" in ck:
            kind = "an incomplete training checkpoint"
        elif "critic_state_dict" in ck or "teacher_state_dict" in ck:
            kind = "weights without optimizer states (slim --weights)"
        else:
            kind = "a policy-only file (a shipped policy, or slim --policy)"
        hint = " (--init_from PATH starts a new teacher run from its weights)" if meta["stage"] == "teacher" else ""
        raise ValueError(f"--resume checkpoint {str(path)!r} lacks {', '.join(missing)}: it is {kind}; resuming "
                         f"needs a training checkpoint of the {meta['stage']} stage (model_<it>.pt, or a "
                         f"tools/slim_checkpoint.py SRC DST file){hint}")
    return ck


def saved_configs(ck: dict, path: str | Path, what: str = "checkpoint", log=None):
    """(EnvCfg, TrainCfg) the checkpoint was trained with; a config this version cannot read is a one-line error."""
    from warp_biped.config import EnvCfg, _from_plain
    from warp_biped.learning.config import TrainCfg

    meta = ck["warp_biped"]
    try:
        env_cfg = EnvCfg.from_saved(meta["env_cfg"], log=log)
    except (ValueError, TypeError) as e:
        raise ValueError(f"{what} {str(path)!r}: its env config does not fit this version ({one_line(e)})") from e
    try:
        tc = _from_plain(TrainCfg, meta["train_cfg"], "TrainCfg")
    except (ValueError, TypeError) as e:
        raise ValueError(f"{what} {str(path)!r}: its training config does not fit this version "
                         f"({one_line(e, 300)})") from e
    return env_cfg, tc


def _usable(p: Path) -> str | None:
    """None if `p` is a checkpoint a resume can use, else why not. Lazy (memory-mapped) loads: only the pickled
    structure is read, not the tensors."""
    try:
        ck = _load(p, "cpu", "checkpoint", mmap=True)
    except (ValueError, OSError) as e:
        return one_line(e)
    if _foreign(ck, p):
        return "not a warp_biped checkpoint"
    if "resume_state" in ck:
        sp = p.with_name(ck["resume_state"])
        if sp.is_file():  # (missing: pruned, so this one resumes with fresh episodes)
            try:
                st = _load(sp, "cpu", "resume state", mmap=True)
            except (ValueError, OSError):
                return f"its {sp.name} does not read"
            if not isinstance(st, dict) or st.get("iter") != ck.get("iter") or (
                    "resume_state_id" in ck and st.get("id") != ck["resume_state_id"]):
                return f"its {sp.name} is another write's"
    return None


def model_files(run: str | Path) -> list[tuple[int, Path]]:
    """The run folder's (iteration, model_<it>.pt), highest iteration first (by number: 525 before 75)."""
    run = Path(run)
    if not run.is_dir():
        return []
    found = [(int(m.group(1)), q) for q in run.iterdir() if (m := _MODEL_NAME.fullmatch(q.name)) and q.is_file()]
    return sorted(found, reverse=True)


def newest_checkpoint(run: str | Path, log=None) -> Path:
    """The run folder's newest complete checkpoint: the highest iteration whose model_<it>.pt reads and whose
    resume state, where present, is its own; `log` hears of each newer one skipped."""
    cks = model_files(run)
    if not cks:
        raise FileNotFoundError(f"--resume: no model_<it>.pt in {run}")
    skipped = []
    for _, q in cks:
        why = _usable(q)
        if why is None:
            if skipped and log is not None:
                log(f"[warp_biped] {run}: skipped {'; '.join(skipped)}")
            return q
        skipped.append(f"{q.name} ({why})")
    raise ValueError(f"no usable checkpoint in {run}: {'; '.join(skipped)}")


def resolve_run(log_root: Path, experiment: str, load_run: str | None) -> Path:
    """--load_run: a run folder's name under log_root/experiment, or a path to one; none: the newest run there."""
    exp = Path(log_root) / experiment
    if load_run:
        for run in (exp / load_run, Path(load_run)):
            if run.is_dir():
                return run
        raise FileNotFoundError(f"--load_run {load_run!r}: no run folder {exp / load_run}"
                                + ("" if Path(load_run).is_absolute() else f" or {load_run}"))
    runs = sorted(d for d in exp.glob("*") if d.is_dir()) if exp.is_dir() else []
    if not runs:
        raise FileNotFoundError(f"--resume: no runs under {exp} (name one with --load_run, or a file with "
                                "--checkpoint)")
    return runs[-1]


def resolve_resume(log_root: Path, experiment: str, load_run: str | None, checkpoint: str | None,
                   log=None) -> Path:
    """The file `train --resume` continues: --checkpoint as a path, or as a name in the run folder (--load_run, or
    the newest run); else that run's newest complete checkpoint."""
    if checkpoint:
        p = Path(checkpoint)
        if p.is_file():
            return p
        if p.is_dir():
            raise ValueError(f"--checkpoint {checkpoint!r} is a folder; pass a model_<it>.pt file, or the run folder "
                             f"as --load_run{_newest_in(p)}")
        if len(p.parts) > 1 and not load_run:
            raise FileNotFoundError(f"--checkpoint {checkpoint!r} does not exist; expected {EXPECTED}")
    try:
        run = resolve_run(log_root, experiment, load_run)
    except FileNotFoundError as e:
        if checkpoint:  # a name to look up in a run, or a mistyped path: say both
            raise FileNotFoundError(f"--checkpoint {checkpoint!r} is no file, and no run folder to look in: {e}") from e
        raise
    if checkpoint:
        ck = run / checkpoint
        if not ck.is_file():
            raise FileNotFoundError(f"--checkpoint {checkpoint!r}: no file {ck}")
        return ck
    return newest_checkpoint(run, log=log)


def resume_command(run: str | Path, device: str = "cpu", world_size: int = 1, max_iterations: int | None = None) -> str:
    """The shell command that continues the run in folder `run` (pasted as printed, from the same directory)."""
    if world_size > 1:
        cmd = ["torchrun", f"--nproc_per_node={world_size}", "-m", "warp_biped.train", "--distributed"]
    else:
        cmd = ["python", "-m", "warp_biped.train"]
    cmd += ["--resume", "--load_run", str(run)]
    if device != "cpu":
        cmd += ["--device", device]  # the default is the CPU, whatever the run trained on
    if max_iterations:
        cmd += ["--max_iterations", str(max_iterations)]
    return shlex.join(cmd)
