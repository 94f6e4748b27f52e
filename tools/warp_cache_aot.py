"""Compiles the env's CUDA kernels ahead of time on a machine without a GPU, into a kernel cache for a GPU machine.

A fresh GPU machine otherwise spends minutes of its first env build compiling CUDA modules (docs/performance.md).
Warp's NVRTC runs without a GPU, so this builds the envs that training, eval and play build (and steps them) on
the CPU, which creates every module they use (mujoco_warp's specialised closures included), then compiles each for
the GPU's architecture with `warp.compile_aot_module`, and packs the cache as xz parts of 15 MB
(`warpcache.part.NN`). On the GPU machine, `cat warpcache.part.* | xz -d | tar xf - -C ~/.cache/warp` restores it
(`tools/train_job.sh` does so from `.warpcache/`). Compiled modules are kept in `--keep`, so a later run compiles
only the modules whose source changed.

Some modules hash differently on CUDA than on the CPU (tile kernels, whose block size is part of the hash, and a few
of Newton's mesh-contact kernels), so the CPU cannot build them for the GPU. `tools/train_job.sh` brings back the
modules a GPU machine compiled itself (`warpcache_gpu.tgz`); `--gpu_modules FILE` keeps them in a folder of their
own beside `--keep` (replaced module by module, never pruned: the CPU cannot tell whether they are still current) and
packs them with the rest.

Both outputs Warp may pick are written (it chooses PTX when the driver is at least as new as its NVRTC, else
CUBIN), for the modules' default block size. Modules that exist only on CUDA, or launches with another block size
(tile kernels), still compile on the machine.

python tools/warp_cache_aot.py --out .warpcache [--arch 90] [--terrains rough plane eval]
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import time
from pathlib import Path


def loaded_modules():
    import warp._src.context as context

    return [m for m in context.user_modules.values() if m.execs]


TARGETS = ("rough", "plane", "eval")


def build_envs(terrains: list[str]) -> None:
    """Steps each target's envs: "rough" and "plane" as training builds them, "eval" as `warp_biped.eval` and
    `play` build theirs (every robot shape colliding, one terrain type per env, on a mesh and on the plane)."""
    import torch

    from warp_biped import BipedEnv, EnvCfg

    envs = []
    for terrain in terrains:
        if terrain == "eval":
            from warp_biped.evaluation.protocol import EvalCfg, make_eval_env

            envs += [make_eval_env(t, 4, 1.0, 1.0, EvalCfg(device="cpu")) for t in ("stairs", "plane")]
        else:
            envs.append(BipedEnv(EnvCfg(num_envs=4, device="cpu", terrain=terrain)))
    for env in envs:
        env.get_observations()
        for _ in range(3):  # resets and every kernel of a step
            env.step(torch.zeros(env.num_envs, env.num_actions))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="folder for warpcache.part.NN (e.g. .warpcache)")
    ap.add_argument("--arch", type=int, default=90, help="CUDA compute capability x 10 (H100/H200: 90)")
    ap.add_argument("--terrains", nargs="+", default=list(TARGETS), choices=TARGETS)
    ap.add_argument("--formats", nargs="+", default=["cubin", "ptx"], choices=["cubin", "ptx"])
    ap.add_argument("--keep", default="~/.cache/warp_biped_aot",
                    help="persistent folder of compiled modules: unchanged modules are not compiled again")
    ap.add_argument("--gpu_modules", nargs="*", default=[],
                    help="warpcache_gpu.tgz files of tools/train_job.sh: modules a GPU machine compiled, packed too")
    a = ap.parse_args(argv)
    for f in a.gpu_modules:
        if not Path(f).is_file():
            raise SystemExit(f"warp_cache_aot.py: --gpu_modules {f!r} is not a file")

    import torch
    import warp as wp

    torch.set_num_threads(1)
    wp.config.log_level = wp.LOG_WARNING
    wp.init()
    t0 = time.perf_counter()
    build_envs(a.terrains)
    mods = loaded_modules()
    print(f"{len(mods)} modules loaded by the env on the CPU ({time.perf_counter() - t0:.0f} s)", flush=True)
    # a persistent folder: a module whose source did not change (same hash, same folder name) is not compiled again
    keep = Path(a.keep).expanduser() / f"sm_{a.arch}"
    cache = keep / Path(wp.config.kernel_cache_dir).name  # the version folder (1.19.0), as under ~/.cache/warp
    cache.mkdir(parents=True, exist_ok=True)
    wp.config.kernel_cache_dir = str(cache)
    failed = []
    t1 = time.perf_counter()
    wanted = {m.get_module_identifier(block_dim=m.options["block_dim"]) for m in mods}
    for old in cache.iterdir():  # modules of older sources: not what this tree loads
        if old.is_dir() and old.name not in wanted:
            shutil.rmtree(old)
    done = 0
    for i, m in enumerate(mods):
        folder = cache / m.get_module_identifier(block_dim=m.options["block_dim"])
        for fmt in a.formats:
            if folder.is_dir() and any(folder.glob(f"*.{fmt}")):
                continue
            try:
                wp.compile_aot_module(m, arch=a.arch, use_ptx=fmt == "ptx")
                done += 1
            except Exception as e:  # one module that does not compile here still compiles on the machine
                failed.append(f"{m.name} ({fmt}): {type(e).__name__}: {e}"[:200])
        if (i + 1) % 10 == 0:
            print(f"  {i + 1}/{len(mods)} modules ({done} compiled), {time.perf_counter() - t1:.0f} s", flush=True)
    for f in cache.rglob("*"):  # the CPU's own artifacts are not needed there
        if f.is_file() and f.suffix not in (".cubin", ".ptx", ".meta"):
            f.unlink()
    gpu = keep.parent / f"gpu_sm_{a.arch}"  # modules compiled on a GPU machine (their archives' folders: 1.19.0/...)
    gpu.mkdir(parents=True, exist_ok=True)
    for f in a.gpu_modules:
        subprocess.run(["tar", "xzf", str(Path(f).resolve()), "-C", str(gpu)], check=True)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    for old in out.glob("warpcache.part.*"):
        old.unlink()
    subprocess.run(f"tar cf - -C {keep} . -C {gpu} . | xz -T0 -6 | split -b 15M -d - {out}/warpcache.part.",
                   shell=True, check=True)
    n = sum(1 for _ in cache.rglob("*.cubin")) + sum(1 for _ in cache.rglob("*.ptx"))
    n_gpu = sum(1 for _ in gpu.rglob("*.cubin")) + sum(1 for _ in gpu.rglob("*.ptx"))
    if n_gpu:
        print(f"{n_gpu} binaries compiled on a GPU machine packed too ({gpu})")
    size = sum(p.stat().st_size for p in out.glob("warpcache.part.*")) / 1e6
    print(f"{n} binaries for sm_{a.arch} in {time.perf_counter() - t1:.0f} s; {size:.1f} MB in {out}/warpcache.part.*")
    for f in failed:
        print("not compiled:", f)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
