"""Export a trained policy: `python -m warp_biped.export --checkpoint PATH [--out DIR] [--onnx]`.

DIR defaults to logs/exported, beside the training runs (logs/ is git-ignored, so an export in a checkout adds no
untracked files).

Writes TorchScript (`<stage>_policy.pt`) with the observation normalizer and encoders inside, and ONNX
(`<stage>_policy.onnx`) when `onnx` is installed (`pip install warp-biped[onnx]`). Both are checked against the
torch policy on random inputs before the command returns; a mismatch is an error.

Inputs: teacher (policy_obs (N,48), privileged (N,45), height_scan (N,187)); student (policy_obs (N,48),
history (N,45,48)). Output: actions (N,12) in the env's action units (target = q0 + 0.25 a).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

from warp_biped.policies import dummy_obs, load_policy

DEFAULT_OUT = "logs/exported"


def _inputs(stage: str, obs):
    if stage == "teacher":
        return (obs["policy"], obs["privileged"], obs["height_scan"])
    return (obs["policy"], obs["history"])


def export(checkpoint: str, out_dir: str, onnx: bool = False, atol: float = 1e-5,
           what: str = "checkpoint") -> list[Path]:
    """`what` names the checkpoint in errors (the CLI: "--checkpoint")."""
    policy = load_policy(checkpoint, device="cpu", what=what)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    obs = dummy_obs(8)
    g = torch.Generator().manual_seed(0)
    for k in obs.keys():
        obs[k] = torch.randn(obs[k].shape, generator=g)
    ref = policy(obs)
    written = []
    module = policy.export_module().eval()
    scripted = torch.jit.script(module)
    path = out / f"{policy.stage}_policy.pt"
    scripted.save(str(path))
    got = torch.jit.load(str(path))(*_inputs(policy.stage, obs))
    err = (got - ref).abs().max().item()
    if err > atol:
        raise RuntimeError(f"TorchScript export differs from the torch policy by {err:.2e} (> {atol})")
    written.append(path)
    print(f"wrote {path} (max |diff| vs torch {err:.1e})")
    if onnx:
        try:
            import onnx  # noqa: F401
        except ImportError as e:
            raise RuntimeError("ONNX export needs `pip install onnx onnxscript` (extra [onnx])") from e
        opath = out / f"{policy.stage}_policy.onnx"
        names = ["policy_obs", "privileged", "height_scan"] if policy.stage == "teacher" else ["policy_obs", "history"]
        torch.onnx.export(
            module,
            _inputs(policy.stage, obs),
            str(opath),
            input_names=names,
            output_names=["actions"],
            dynamic_axes={n: {0: "batch"} for n in names + ["actions"]},
        )
        written.append(opath)
        try:
            import onnxruntime as ort

            sess = ort.InferenceSession(str(opath))
            o = sess.run(None, {n: t.numpy() for n, t in zip(names, _inputs(policy.stage, obs))})[0]
            err = float(abs(torch.from_numpy(o) - ref).max())
            if err > 1e-4:
                raise RuntimeError(f"ONNX export differs from the torch policy by {err:.2e}")
            print(f"wrote {opath} (max |diff| vs torch {err:.1e})")
        except ImportError:
            print(f"wrote {opath} (onnxruntime not installed: not checked)")
    return written


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m warp_biped.export", description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True, help="a checkpoint, or teacher / student: the shipped policies")
    p.add_argument("--out", default=DEFAULT_OUT, help=f"output folder (default {DEFAULT_OUT})")
    p.add_argument("--onnx", action="store_true")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    try:
        export(a.checkpoint, a.out, a.onnx, what="--checkpoint")
    except (ValueError, FileNotFoundError, RuntimeError) as e:
        print(f"{p.prog}: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
