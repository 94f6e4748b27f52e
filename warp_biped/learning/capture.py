"""One training step run eagerly, replayed from a CUDA graph, or through torch.compile (`TrainCfg.update_capture`).

A step is a function of no arguments that reads and writes fixed tensors (the rollout, the mini-batch indices, the
parameters, the optimizer's state, the loss sums), so the same function is what runs eagerly and what a graph
records. A captured graph replays with the tensors it was recorded on: the caller's `key` returns those tensors and
the flags and numbers that shaped the step (which parameters train, train or eval mode, the loss coefficients and
the optimizer's settings, which the graph holds as constants), and a key that changes (an optimizer
state loaded from a checkpoint, the actor frozen or released by the critic warm-up) retires the graph. A new one is
recorded after a few eager steps on a side stream, which create whatever the step allocates lazily (optimizer
state, gradients, cuBLAS workspaces) outside the capture, as CUDA graphs require; the capture records on that same
stream, and the last eager step runs with torch's sync-debug mode raising, so a host sync (which a capture cannot
hold) is named where it happens rather than failing the capture later.
"""

from __future__ import annotations

import collections
import contextlib
import gc
from collections.abc import Callable

import torch

CAPTURE_MODES = ("none", "cuda_graph", "compile")


def check_capture(mode, device, where: str) -> str:
    """`mode` if it is one of CAPTURE_MODES and fits `device`, else a ValueError naming `where`."""
    if mode not in CAPTURE_MODES:
        raise ValueError(f"{where} must be one of {', '.join(repr(m) for m in CAPTURE_MODES)}, got {mode!r}")
    if mode == "cuda_graph" and torch.device(device).type != "cuda":
        raise ValueError(f"{where}='cuda_graph' needs a CUDA device, got {str(device)!r} (use 'none' or 'compile')")
    return mode


Key = tuple[tuple[torch.Tensor, ...], tuple]


#: aten ops that make the host wait for the device: `_local_scalar_dense` is what `.item()`, `bool()`, `float()`
#: and `.tolist()` of a tensor come down to (from Python or from inside another op, as in torch.normal's check that
#: std >= 0), the others size their output by the data. Each one is a host sync eagerly and an error inside a CUDA
#: graph capture, which records and does not run.
HOST_READ_OPS = frozenset({
    "aten::_local_scalar_dense", "aten::nonzero", "aten::masked_select", "aten::_unique", "aten::_unique2",
    "aten::unique_dim", "aten::unique_consecutive", "aten::unique_dim_consecutive", "aten::equal",
})


def host_reads(fn: Callable[[], object]) -> collections.Counter:
    """The host reads one call of `fn` makes (HOST_READ_OPS), counted under the outermost aten op that made each,
    e.g. "aten::normal > aten::_local_scalar_dense" (a read from Python is "aten::item > ..."). The CPU profiler
    records every op the dispatcher runs, those nested inside other ops too, so this sees the reads that patching
    `torch.Tensor.item` cannot (C++ calls it directly), on the CPU as on CUDA. On the CPU a kernel may read a
    tensor in host memory that its CUDA kernel reads on the device (the fused Adam's step counters): the outer op
    tells them apart."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        fn()
    reads: collections.Counter = collections.Counter()
    for e in prof.events():
        if e.name not in HOST_READ_OPS:
            continue
        outer, parent = e, e.cpu_parent
        while parent is not None:
            if parent.name.startswith("aten::"):
                outer = parent
            parent = parent.cpu_parent
        reads[f"{outer.name} > {e.name}"] += 1
    return reads


@contextlib.contextmanager
def no_host_sync(where: str):
    """On CUDA, torch's sync-debug mode at "error" while the block runs: an operation that would make the host wait
    (`.item()` and the like, a blocking copy, `nonzero`) raises where it runs, named by `where`, instead of
    invalidating a capture that then fails later with "operation failed due to a previous error during capture".
    Nothing on a machine without CUDA (see `host_reads`)."""
    if not torch.cuda.is_available():
        yield
        return
    mode = torch.cuda.get_sync_debug_mode()
    torch.cuda.set_sync_debug_mode("error")
    try:
        yield
    except RuntimeError as e:
        if "synchroniz" not in str(e):
            raise
        raise RuntimeError(f"{where} waits for the device, which a CUDA graph cannot capture (traceback above "
                           f"names the operation): {e}; run update_capture='none' meanwhile") from e
    finally:
        torch.cuda.set_sync_debug_mode(mode)


def _same_key(a: Key | None, b: Key) -> bool:
    # tensors by identity (the graph holds their addresses), flags by value
    return (a is not None and len(a[0]) == len(b[0]) and all(x is y for x, y in zip(a[0], b[0]))
            and a[1] == b[1])


class CapturedStep:
    """Calls `fn` as `mode` says. "cuda_graph": `warmup` eager calls on a side stream, then one capture, then
    replays while `key()` stays the same. "compile": `torch.compile(fn, mode="reduce-overhead")`. "none": `fn`."""

    def __init__(self, fn: Callable[[], None], mode: str, key: Callable[[], Key] | None = None,
                 warmup: int = 3) -> None:
        if mode not in CAPTURE_MODES:
            raise ValueError(f"capture mode must be one of {CAPTURE_MODES}, got {mode!r}")
        if warmup < 1:
            raise ValueError(f"a captured step needs at least one warm-up call, got warmup={warmup}")
        self.fn, self.mode, self.warmup = fn, mode, warmup
        self.name = getattr(fn, "__qualname__", repr(fn))
        self._key_fn = key or (lambda: ((), ()))
        self._graph: torch.cuda.CUDAGraph | None = None
        self._graph_key: Key | None = None
        self._warm_key: Key | None = None
        self._warm_calls = 0
        self._stream: torch.cuda.Stream | None = None
        self.captures = 0  #: graphs recorded so far (a test reads it: a replay, not a capture per call)
        self.replays = 0
        self._run = torch.compile(fn, mode="reduce-overhead") if mode == "compile" else fn

    def __call__(self) -> None:
        if self.mode != "cuda_graph":
            self._run()
            return
        key = self._key_fn()
        if self._graph is not None and _same_key(self._graph_key, key):
            self._graph.replay()
            self.replays += 1
            return
        self._graph = None  # retired: its tensors are no longer the step's
        if not _same_key(self._warm_key, key):
            self._warm_key, self._warm_calls = key, 0
        if self._warm_calls < self.warmup:
            self._warm_calls += 1
            if self._warm_calls == self.warmup:
                # the last eager call before the capture runs what the graph will record, lazy set-up done
                with no_host_sync(self.name):
                    self._eager_on_side_stream()
            else:
                self._eager_on_side_stream()
            return
        graph = self._capture()
        self._graph, self._graph_key = graph, key
        self.captures += 1
        graph.replay()
        self.replays += 1

    def _capture(self) -> torch.cuda.CUDAGraph:
        graph = torch.cuda.CUDAGraph()
        # no garbage collection while recording: a collected Warp array would free device memory mid-capture, which
        # invalidates it
        collecting = gc.isenabled()
        gc.disable()
        try:
            # recorded on the warm-up stream: what cuBLAS sets up per stream (its workspaces) exists already
            with torch.cuda.graph(graph, stream=self._side_stream()):  # records only: the step runs at replay
                self.fn()
        except RuntimeError as e:
            raise RuntimeError(f"capturing {self.name} as a CUDA graph failed: {e}; `capture.host_reads` lists "
                               "its host reads (none may remain); run update_capture='none' meanwhile") from e
        finally:
            if collecting:
                gc.enable()
        return graph

    def _side_stream(self) -> torch.cuda.Stream:
        if self._stream is None:
            self._stream = torch.cuda.Stream()
        return self._stream

    def _eager_on_side_stream(self) -> None:
        side, main = self._side_stream(), torch.cuda.current_stream()
        side.wait_stream(main)
        with torch.cuda.stream(side):
            self.fn()
        main.wait_stream(side)


class StaticInputs:
    """Named tensors a step reads at fixed addresses. `bind(name, src)` returns the tensor held under `name`: the
    source itself the first time (and whenever its shape, dtype or device changes), so a source its owner keeps and
    writes in place costs nothing; a source the owner has replaced by a new tensor (rsl-rl's `compute_returns`
    rebinds the advantages every iteration) is copied into the held one. An inference tensor (made under
    `torch.inference_mode`, as those advantages are) cannot be written outside it, and a non-contiguous one would
    not reshape as a view, so either is held as a contiguous copy."""

    def __init__(self) -> None:
        self._held: dict[str, torch.Tensor] = {}

    def bind(self, name: str, src: torch.Tensor) -> torch.Tensor:
        held = self._held.get(name)
        if held is None or held.shape != src.shape or held.dtype != src.dtype or held.device != src.device:
            # held contiguous, so the caller's reshapes of it are views: a reshape that copied would hand a graph a
            # temporary, freed once the caller lets go of it while the graph still reads its address
            keep = not src.is_inference() and src.is_contiguous()
            held = self._held[name] = src if keep else src.clone(memory_format=torch.contiguous_format)
            return held
        if held is not src:
            held.copy_(src)
        return held

    def held(self) -> tuple[torch.Tensor, ...]:
        return tuple(self._held.values())
