"""WorkerVecEnv: one rsl-rl VecEnv of N robots stepped by K CPU processes, each with its own Warp BipedEnv.

Warp's CPU kernels run on one thread, so an in-process BipedEnv on the CPU uses one core whatever the machine has.
Here worker k (a "spawn" process: Warp initialises in it, nothing is forked) simulates worlds start_k..stop_k-1 of
the env `cfg` describes, as `BipedEnv(cfg, worlds=(start_k, stop_k))`: the slices get exactly the random streams,
terrain tiles and curriculum draws they have in the whole env, so for the same actions the concatenated rollout of
any K equals the in-process `BipedEnv(cfg)` rollout bit for bit (observations, rewards, dones, time-outs, AMP
states, episode logs, terrain levels).

Per step nothing is pickled: actions go to the workers and every output comes back through shared-memory torch
tensors of all N rows (each worker writes its own rows), with one byte through each worker's pipe to say "step" and
one back to say "done". Other commands (reset, state save and load, episode lengths, config edits) are pickled
messages. A worker that raises sends its traceback, which the main process raises as `WorkerError`; one that dies
without a word (killed, segfault) is seen through its process sentinel; a wait longer than `step_timeout` is an
error too. `close()` (also at exit, and on leaving a `with` block) stops the workers.

    env = WorkerVecEnv(EnvCfg(num_envs=256, device="cpu"), num_workers=4)
    obs = env.get_observations()          # TensorDict of shared tensors, overwritten in place every step
    obs, rew, done, extras = env.step(actions)
"""

from __future__ import annotations

import atexit
import copy
import os
import pickle
import signal
import time
import traceback
import weakref
from multiprocessing.connection import wait

import torch
import torch.multiprocessing as mp
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from warp_biped.config import EnvCfg
from warp_biped.worker_plan import check_num_workers, resolve_num_workers, split_worlds

_STEP, _DONE = b"s", b"d"
_START_HINT = (". Its stderr (above) says why; a script that starts workers must do so under "
               "`if __name__ == \"__main__\":`, since each spawned worker imports the script first")


class WorkerError(RuntimeError):
    """A worker process failed: its traceback, or how it died, is in the message."""


# ---------------------------------------------------------------------------- worker process
def _worker_outputs(env) -> dict[str, torch.Tensor]:
    """What a worker copies into shared memory after every step: the observation groups and the step's outputs."""
    out = {f"obs.{k}": v for k, v in env.obs_buf.items()}
    out.update({
        "rew": env.rew_buf,
        "dones": env.reset_buf,
        "time_outs": env.time_out_buf,
        "amp_obs_next": env.amp_obs_next,
        "episode_length": env.episode_length_buf,
        "termination_cause": env.termination_cause,
        "commands": env.commands,
    })
    if env.terrain is not None:
        out["terrain_levels"] = env.terrain.curriculum.levels
    return out


def _worker_main(cfg: EnvCfg, worlds: tuple[int, int], conn, torch_threads: int) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the main process's to handle; it closes the workers
    try:
        torch.set_num_threads(torch_threads)
        import warp as wp

        wp.config.log_level = wp.LOG_WARNING
        from warp_biped.env import BipedEnv
        from warp_biped.kernels import rewards

        class SliceEnv(BipedEnv):
            finished_sums = None  # shared rows: the episode sums of this step's finished episodes, before resets

            def _log_finished_episodes(self) -> None:
                super()._log_finished_episodes()
                if self.finished_sums is not None:
                    self.finished_sums.copy_(self.episode_sums)  # the step's resets clear them next

        env = SliceEnv(cfg, worlds=worlds)
        outs = _worker_outputs(env)
        info = {
            "shapes": {k: (tuple(v.shape[1:]), v.dtype) for k, v in outs.items()},
            "reward_terms": list(rewards.REWARD_TERMS),
            "terrain": None,
        }
        if env.terrain is not None:
            t = env.terrain
            info["terrain"] = {"type_onehot": t._type_onehot.numpy().copy(),
                               "level_type_names": list(t.level_type_names)}
        conn.send(("ready", info))
        shared = conn.recv()  # {name: (N, ...) shared tensor}; this worker writes rows start..stop-1
        start, stop = worlds
        pairs = [(outs[k], shared[k][start:stop]) for k in outs]
        actions = shared["actions"][start:stop]
        env.finished_sums = shared["finished_sums"][start:stop]

        def publish():
            for src, dst in pairs:
                dst.copy_(src)

        publish()
        conn.send_bytes(_DONE)
        while True:
            msg = conn.recv_bytes()
            if msg == _STEP:
                env.step(actions)
                publish()
                conn.send_bytes(_DONE)
                continue
            cmd, arg = pickle.loads(msg)
            result = None
            if cmd == "close":
                conn.send_bytes(pickle.dumps(("ok", None)))
                return
            if cmd == "reset":
                env.reset()
            elif cmd == "episode_length":
                env.episode_length_buf = shared["episode_length"][start:stop]
            elif cmd == "cfg":
                env.cfg = arg
            elif cmd == "state_dict":
                result = env.state_dict()
            elif cmd == "load_state_dict":
                env.load_state_dict(arg)
            else:
                raise ValueError(f"unknown worker command {cmd!r}")
            publish()
            conn.send_bytes(pickle.dumps(("ok", result)))
    except (EOFError, BrokenPipeError, KeyboardInterrupt):
        return  # the main process went away: nothing to report to
    except BaseException:
        try:
            conn.send_bytes(pickle.dumps(("error", traceback.format_exc())))
        except Exception:
            pass
        raise SystemExit(1) from None


# ---------------------------------------------------------------------------- main process
class WorkerVecEnv(VecEnv):
    """See the module docstring. `cfg`: the whole env (device "cpu"); `num_workers`: K processes (1..num_envs);
    `torch_threads`: torch's threads in each worker; `start_timeout` / `step_timeout`: seconds before a worker
    that has not answered is an error (the first start on a cold Warp kernel cache compiles for minutes)."""

    def __init__(self, cfg: EnvCfg, num_workers: int, *, torch_threads: int = 1, start_timeout: float = 900.0,
                 step_timeout: float = 300.0):
        cfg.validate()
        self.num_workers = k = check_num_workers(num_workers, cfg.num_envs, cfg.device)
        if k < 1 or str(cfg.device) != "cpu":
            raise ValueError(f"WorkerVecEnv steps CPU envs in num_workers >= 1 processes, got {num_workers} and "
                             f"device {cfg.device!r}")
        self.cfg = cfg
        self.num_envs = n = cfg.num_envs
        self.num_actions = 12
        self.max_episode_length = cfg.max_episode_length
        self.step_dt = cfg.step_dt
        self.device = "cpu"
        self.worlds = split_worlds(n, k)
        self.step_timeout = float(step_timeout)
        self._procs, self._conns = [], []
        self._closed = False
        self._failed: str | None = None
        atexit.register(_close_at_exit, weakref.ref(self))
        ctx = mp.get_context("spawn")
        # the children read these at start, before torch creates its thread pools
        saved = {v: os.environ.get(v) for v in ("OMP_NUM_THREADS", "MKL_NUM_THREADS")}
        os.environ.update({v: str(torch_threads) for v in saved})
        try:
            for i, w in enumerate(self.worlds):
                parent, child = ctx.Pipe()
                p = ctx.Process(target=_worker_main, args=(cfg, w, child, torch_threads),
                                name=f"warp_biped-worker-{i}", daemon=True)
                p.start()
                child.close()
                self._procs.append(p)
                self._conns.append(parent)
        finally:
            for v, old in saved.items():
                if old is None:
                    os.environ.pop(v, None)
                else:
                    os.environ[v] = old
        try:
            infos = [self._reply(i, start_timeout, "start") for i in range(k)]
            self._setup_shared(infos)
            for i in range(k):
                self._conns[i].send(self._shared)
            self._wait_done(range(k), start_timeout, "start")
        except BaseException:
            self.close()
            raise

    # ------------------------------------------------------------------ setup
    def _setup_shared(self, infos: list) -> None:
        n, info = self.num_envs, infos[0]
        sh = {name: torch.zeros((n, *shape), dtype=dtype) for name, (shape, dtype) in info["shapes"].items()}
        sh["actions"] = torch.zeros(n, self.num_actions)
        sh["finished_sums"] = torch.zeros(n, len(info["reward_terms"]))
        for t in sh.values():
            t.share_memory_()
        self._shared = sh
        groups = {k.removeprefix("obs."): v for k, v in sh.items() if k.startswith("obs.")}
        self.obs_buf = TensorDict(groups, batch_size=[n], device="cpu")
        self.rew_buf, self.reset_buf, self.time_out_buf = sh["rew"], sh["dones"], sh["time_outs"]
        self.amp_obs_next = sh["amp_obs_next"]
        self.termination_cause = sh["termination_cause"]
        self.commands = sh["commands"]
        self._terms = info["reward_terms"]
        self._episode_means = torch.zeros(len(self._terms))
        self._terrain = None
        if info["terrain"] is not None:
            onehot = torch.cat([torch.from_numpy(i["terrain"]["type_onehot"]) for i in infos])
            self._terrain = {"levels": sh["terrain_levels"], "onehot": onehot, "counts": onehot.sum(0).clamp(min=1.0),
                             "names": info["terrain"]["level_type_names"]}
        self._synced_cfg = copy.deepcopy(self.cfg)

    # ------------------------------------------------------------------ talking to the workers
    def _describe(self, i: int) -> str:
        a, b = self.worlds[i]
        return f"worker {i} of {self.num_workers} (envs {a}..{b - 1}, pid {self._procs[i].pid})"

    def _fail(self, message: str):
        self._failed = message
        self.close()
        raise WorkerError(message)

    def _check_usable(self) -> None:
        if self._failed is not None:
            raise WorkerError(f"the env's workers stopped after an earlier failure: {self._failed}")
        if self._closed:
            raise WorkerError("the env was closed")

    def _await(self, pending: set[int], timeout: float, what: str) -> dict[int, bytes]:
        """One message from each worker in `pending`; WorkerError as soon as one reports an error, dies or stays
        silent past `timeout` seconds."""
        got, deadline = {}, time.monotonic() + timeout
        by_conn = {self._conns[i]: i for i in pending}
        by_sentinel = {self._procs[i].sentinel: i for i in pending}
        while by_conn:
            left = deadline - time.monotonic()
            ready = wait(list(by_conn) + list(by_sentinel), timeout=left) if left > 0 else []
            if not ready:
                late = ", ".join(self._describe(i) for i in sorted(by_conn.values()))
                self._fail(f"{what}: no answer within {timeout:g} s from {late}")
            for obj in ready:
                if obj not in by_conn:
                    continue
                i = by_conn.pop(obj)
                by_sentinel.pop(self._procs[i].sentinel, None)
                try:
                    msg = obj.recv_bytes()
                except (EOFError, OSError):
                    self._procs[i].join(1.0)
                    self._fail(f"{what}: {self._describe(i)} died without a report, exit code "
                               f"{self._procs[i].exitcode} (a negative code is the signal that killed it)")
                if msg != _DONE:
                    status, payload = pickle.loads(msg)
                    if status == "error":
                        self._fail(f"{what}: {self._describe(i)} raised:\n{payload}")
                got[i] = msg
            for obj in ready:
                i = by_sentinel.get(obj)
                if i is None or self._conns[i].poll():  # a report written before it exited is read first
                    continue
                self._procs[i].join(1.0)
                self._fail(f"{what}: {self._describe(i)} died without a report, exit code "
                           f"{self._procs[i].exitcode} (a negative code is the signal that killed it)"
                           + (_START_HINT if what == "start" else ""))
        return got

    def _reply(self, i: int, timeout: float, what: str):
        msg = self._await({i}, timeout, what)[i]
        if msg == _DONE:
            return None
        return pickle.loads(msg)[1]

    def _wait_done(self, workers, timeout: float, what: str) -> None:
        got = self._await(set(workers), timeout, what)
        bad = [i for i, m in got.items() if m != _DONE]
        if bad:
            self._fail(f"{what}: unexpected answer from {self._describe(bad[0])}")

    def _command(self, cmd: str, arg=None, args: list | None = None) -> list:
        """Sends (cmd, arg) to every worker (or args[i] to worker i) and returns their results in order."""
        self._check_usable()
        for i, conn in enumerate(self._conns):
            conn.send_bytes(pickle.dumps((cmd, args[i] if args is not None else arg)))
        got = self._await(set(range(self.num_workers)), self.step_timeout, cmd)
        return [pickle.loads(got[i])[1] for i in range(self.num_workers)]

    # ------------------------------------------------------------------ VecEnv API
    @property
    def episode_length_buf(self) -> torch.Tensor:
        """(N,) int32 policy steps since each env's reset (assigning sends the new lengths to the workers)."""
        return self._shared["episode_length"]

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:
        # rsl-rl assigns a new tensor (init_at_random_ep_len)
        self._shared["episode_length"].copy_(torch.as_tensor(value))
        self._command("episode_length")

    def get_observations(self) -> TensorDict:
        return self.obs_buf

    def reset(self) -> TensorDict:
        self._sync_cfg()
        self._command("reset")
        return self.obs_buf

    def _sync_cfg(self) -> None:
        """Edits of `cfg` between steps (noise off, a range changed) reach the workers, as BipedEnv follows them."""
        if self.cfg != self._synced_cfg:
            self.cfg.validate()
            if self.cfg.num_envs != self.num_envs or self.cfg.device != "cpu":
                raise ValueError("WorkerVecEnv: cfg.num_envs and cfg.device cannot change after construction")
            self._command("cfg", self.cfg)
            self._synced_cfg = copy.deepcopy(self.cfg)
            self.max_episode_length = self.cfg.max_episode_length

    def step(self, actions: torch.Tensor):
        if not isinstance(actions, torch.Tensor) or tuple(actions.shape) != (self.num_envs, self.num_actions):
            kind = type(actions).__module__ + "." + type(actions).__qualname__
            shape = f" of shape {tuple(actions.shape)}" if hasattr(actions, "shape") else ""
            raise ValueError(f"actions must be a torch.Tensor of shape ({self.num_envs}, {self.num_actions}), got a "
                             f"{kind}{shape}")
        self._check_usable()
        self._sync_cfg()
        self._shared["actions"].copy_(actions)
        for conn in self._conns:
            conn.send_bytes(_STEP)
        self._wait_done(range(self.num_workers), self.step_timeout, "step")
        self._log_finished_episodes()
        extras = {"time_outs": self.time_out_buf, "episode": self._episode_extras(), "amp_obs_next": self.amp_obs_next}
        return self.obs_buf, self.rew_buf, self.reset_buf, extras

    def _log_finished_episodes(self) -> None:
        """BipedEnv's extras['episode'] over all N envs: the same sums in the same order, so the same numbers."""
        done = self.reset_buf.unsqueeze(1).float()
        count = done.sum()
        means = (self._shared["finished_sums"] * done).sum(0) / count.clamp(min=1.0) / self.cfg.episode_length_s
        self._episode_means = torch.where(count > 0, means, self._episode_means)

    def _episode_extras(self) -> dict:
        out = dict(zip(self._terms, self._episode_means.unbind()))
        t = self._terrain
        if t is not None:
            levels = t["levels"].float()
            out["terrain_level"] = levels.mean()
            if t["names"]:
                means = levels @ t["onehot"] / t["counts"]
                out.update({f"terrain_level/{name}": means[j] for j, name in enumerate(t["names"])})
        return out

    # ------------------------------------------------------------------ checkpointing
    def state_dict(self) -> dict:
        """Every worker's BipedEnv.state_dict (host numpy copies) with its world range; `load_state_dict` needs
        the same split (the same num_envs and number of workers)."""
        states = self._command("state_dict")
        return {"vec_workers": {"num_envs": self.num_envs, "worlds": [list(w) for w in self.worlds],
                                "states": states},
                "episode_log": dict(zip(self._terms, self._episode_means.tolist()))}

    def load_state_dict(self, state: dict) -> None:
        saved = state.get("vec_workers")
        if saved is None:
            raise ValueError(f"this env state was saved by an env in one process (--num_workers 1); this env has "
                             f"{self.num_workers} workers: resume with --num_workers 1")
        worlds = [tuple(w) for w in saved["worlds"]]
        if saved["num_envs"] != self.num_envs or worlds != self.worlds:
            raise ValueError(f"this env state was saved by {len(worlds)} workers over {saved['num_envs']} envs; this "
                             f"env has {self.num_workers} over {self.num_envs}: resume with --num_workers "
                             f"{len(worlds)}")
        self._command("load_state_dict", args=saved["states"])
        old = dict(zip(self._terms, self._episode_means.tolist()))
        self._episode_means = torch.tensor([state.get("episode_log", {}).get(k, old[k]) for k in self._terms],
                                           dtype=torch.float32)

    # ------------------------------------------------------------------ shutdown
    def close(self, timeout: float = 10.0) -> None:
        """Stops the workers (a polite request first, then terminate). Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        for p, conn in zip(self._procs, self._conns):
            if self._failed is not None and p.is_alive():
                p.kill()  # a hung or stopped worker answers nothing, SIGTERM included
            elif p.is_alive():
                try:
                    conn.send_bytes(pickle.dumps(("close", None)))
                except (OSError, ValueError):
                    pass
        deadline = time.monotonic() + timeout
        for p in self._procs:
            p.join(max(0.0, deadline - time.monotonic()))
            if p.is_alive():
                p.terminate()
                p.join(2.0)
            if p.is_alive():
                p.kill()
                p.join(2.0)
        for conn in self._conns:
            conn.close()

    def __enter__(self) -> WorkerVecEnv:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close(timeout=2.0)
        except Exception:
            pass


def _close_at_exit(ref) -> None:
    env = ref()
    if env is not None:
        env.close()


# ---------------------------------------------------------------------------- the trainer's env
#: the default gives each worker at least this many envs: a step costs ~1.3 ms of fixed Warp launch work plus
def make_env(cfg: EnvCfg, num_workers: int | None = None, *, saved_state: dict | None = None,
             distributed: bool = False, log=print):
    """The env `python -m warp_biped.train` trains on: WorkerVecEnv(cfg, K) for K > 1 (`resolve_num_workers`),
    else BipedEnv(cfg)."""
    from warp_biped.env import BipedEnv

    k = resolve_num_workers(cfg, num_workers, saved_state=saved_state, distributed=distributed, log=log)
    if k <= 1:
        return BipedEnv(cfg)
    log(f"[warp_biped] {cfg.num_envs} envs in {k} worker processes (--num_workers {k}): envs "
        + ", ".join(f"{a}..{b - 1}" for a, b in split_worlds(cfg.num_envs, k)), flush=True)
    return WorkerVecEnv(cfg, k)
