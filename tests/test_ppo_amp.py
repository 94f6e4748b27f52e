"""warp_biped.learning: the fused PPO + AMP update against rsl-rl's PPO.update plus AMPPPO's discriminator steps
(same seeds, same rollouts: same parameters and optimizer states to float rounding), its single host read, its
capture modes, its pieces (in-place normalizer, device-side Adam, step capture) and its config switches.

On a GPU, the CUDA-graph case runs for real: `python -m pytest -q tests/test_ppo_amp.py -k cuda`."""

import contextlib
import io

import pytest
import torch

torch.set_num_threads(1)

from rsl_rl.modules import EmpiricalNormalization  # noqa: E402
from rsl_rl.runners import OnPolicyRunner  # noqa: E402
from toy_env import ToyBipedEnv, synthetic_clips  # noqa: E402

from warp_biped import rollout_checks  # noqa: E402
from warp_biped.amp import AMPPPO  # noqa: E402
from warp_biped.amp_data import MotionLibrary  # noqa: E402
from warp_biped.learning import capture, normalization, ppo_amp  # noqa: E402
from warp_biped.learning.optim import make_device_side, plain_state_dict  # noqa: E402

OLD, FUSED = "warp_biped.amp:AMPPPO", "warp_biped.learning.ppo_amp:FusedAMPPPO"
GROUPS = ["policy", "privileged", "height_scan"]
STEPS = 8
TEACHER = {"class_name": "warp_biped.models:TeacherModel", "hidden_dims": [32], "obs_normalization": True,
           "terrain_encoder_dims": [32], "privileged_encoder_dims": [16],
           "distribution_cfg": {"class_name": "GaussianDistribution"}}


def _cfg(class_name, actor=None, amp=None, **alg):
    return {
        "num_steps_per_env": STEPS,
        "save_interval": 100,
        "obs_groups": {"actor": list(GROUPS), "critic": list(GROUPS)},
        "algorithm": {
            "class_name": class_name,
            "num_learning_epochs": 3,
            "num_mini_batches": 2,
            # a small KL target: the adaptive rate moves during the update (checked below)
            "desired_kl": 0.001,
            "amp_cfg": {"hidden_dims": [64, 32], "mini_batch_size": 32, "num_mini_batches": 3,
                        "learning_rate": 1e-3, "replay_buffer_size": 1000, **(amp or {})},
            **alg,
        },
        "actor": actor or {"class_name": "MLPModel", "hidden_dims": [32], "obs_normalization": True,
                           "distribution_cfg": {"class_name": "GaussianDistribution"}},
        "critic": {"class_name": "MLPModel", "hidden_dims": [32], "obs_normalization": True},
    }


def _train(class_name, iterations=2, device="cpu", reseed=False, **kw):
    """A runner built from seed 0 on the toy env, `iterations` x (rollout, returns, update). Returns the algorithm
    and each update's logs. `reseed`: the torch seed is set before each rollout and each discriminator phase, so
    runs whose updates draw their random numbers differently (a compiled step, a CUDA graph) still compare."""
    torch.manual_seed(0)
    clips, fps = synthetic_clips()
    cfg = _cfg(class_name, **kw)
    cfg["algorithm"]["amp_cfg"]["motion_library"] = MotionLibrary(clips, fps, device=device)
    env = ToyBipedEnv(num_envs=16, device=device)
    with contextlib.redirect_stdout(io.StringIO()):  # rsl-rl prints the networks
        runner = OnPolicyRunner(env, cfg, log_dir=None, device=device)
    alg = runner.alg
    if reseed:
        disc_update = alg.update_discriminator

        def update_discriminator():
            torch.manual_seed(123)
            return disc_update()

        alg.update_discriminator = update_discriminator
    obs, logs = env.get_observations(), []
    for it in range(iterations):
        if reseed:
            torch.manual_seed(1000 + it)
        obs = _rollout(runner, env, obs)
        logs.append({**alg.update(), **alg.amp_logs})  # losses, and the AMP/ metrics the log gets beside them
    return alg, logs


def _rollout(runner, env, obs):
    for _ in range(STEPS):
        obs = rollout_checks.rollout_step(runner, env, obs, clear_full_storage=False)
    with torch.inference_mode():
        runner.alg.compute_returns(obs)
    return obs


TOL = {"rtol": 1e-5, "atol": 1e-6}


def _assert_same_state(a, b, ppo=True, disc=True, **tol):
    tol = tol or TOL
    names = (["actor", "critic"] if ppo else []) + (["discriminator"] if disc else [])
    for name in names:
        sa, sb = getattr(a, name).state_dict(), getattr(b, name).state_dict()
        assert sa.keys() == sb.keys()
        for k in sa:
            torch.testing.assert_close(sb[k], sa[k], **tol, msg=lambda m, k=k, n=name: f"{n}.{k}: {m}")
    opts = ([("optimizer", a.optimizer, b.optimizer)] if ppo else []) \
        + ([("disc_optimizer", a.disc_optimizer, b.disc_optimizer)] if disc else [])
    for name, oa, ob in opts:
        sa, sb = oa.state_dict(), ob.state_dict()
        assert sa["state"].keys() == sb["state"].keys() and len(sa["state"]) > 0, name
        for i, st in sa["state"].items():
            for k, v in st.items():
                torch.testing.assert_close(sb["state"][i][k].cpu(), v.cpu(), **tol,
                                           msg=lambda m, k=k, i=i, n=name: f"{n} state {i}.{k}: {m}")
        for ga, gb in zip(sa["param_groups"], sb["param_groups"]):
            assert float(gb["lr"]) == pytest.approx(float(ga["lr"]), rel=1e-5), name


def _assert_same_logs(la, lb):
    shared = la.keys() & lb.keys()
    assert {"value", "surrogate", "entropy", "amp_loss", "amp_grad_penalty", "AMP/style_reward",
            "AMP/accuracy_policy", "AMP/style_share"} <= shared
    for k in shared:
        assert lb[k] == pytest.approx(la[k], rel=1e-4, abs=1e-6), k


# ---------------------------------------------------------------------------- against rsl-rl's update
@pytest.mark.parametrize("variant", [
    {},
    {"normalize_advantage_per_mini_batch": True, "use_clipped_value_loss": False, "entropy_coef": 0.0},
    {"schedule": "fixed", "max_grad_norm": 0.05, "amp": {"max_grad_norm": 0.1, "weight_decay": 1e-3}},
], ids=["defaults", "per_batch_advantages_no_value_clip", "fixed_lr_tight_clipping"])
def test_fused_update_gives_rsl_rl_update_and_amp_step_parameters(variant):
    """Two iterations: the second rollout runs on the first update's parameters, so the random stream after an
    update (the discriminator's draws, the next actions) is rsl-rl's too."""
    old, old_logs = _train(OLD, **variant)
    new, new_logs = _train(FUSED, **variant)
    _assert_same_state(old, new)
    for la, lb in zip(old_logs, new_logs):
        _assert_same_logs(la, lb)
    assert new.learning_rate == pytest.approx(old.learning_rate, rel=1e-5)
    if variant.get("schedule") != "fixed":
        assert old.learning_rate != 1e-3  # the KL schedule acted
    assert 0.0 < new_logs[-1]["clip_fraction"] <= 1.0 and new_logs[-1]["kl"] > 0.0


def test_fused_update_matches_with_teacher_model_critic_warmup_and_latent_adaptation():
    """The project's teacher network, its first update with the actor frozen, then with the latent pulled toward
    the adaptation module's estimate (AMPPPO's PPO mini-batches then carry l_hat instead of the history)."""
    kw = {"actor": TEACHER, "critic_warmup_updates": 1,
          "adaptation_cfg": {"coef": 0.5, "ramp_updates": 0, "hidden_dims": [32]}}
    old, old_logs = _train(OLD, iterations=3, **kw)
    new, new_logs = _train(FUSED, iterations=3, **kw)
    assert [d["actor_frozen"] for d in new_logs] == [1.0, 0.0, 0.0]
    assert new_logs[-1]["roa_coef"] == 0.5
    # three iterations: Adam turns rounding-level differences of near-zero gradients into steps of up to the
    # learning rate, so a few weights differ by more than 1e-6
    _assert_same_state(old, new, rtol=1e-5, atol=1e-5)
    for la, lb in zip(old_logs, new_logs):
        _assert_same_logs(la, lb)
    for k, v in old.adaptation.module.state_dict().items():
        torch.testing.assert_close(new.adaptation.module.state_dict()[k], v, **TOL)


def test_fused_ppo_without_amp_matches_rsl_rl_ppo():
    def train(class_name):
        torch.manual_seed(0)
        cfg = _cfg(class_name)
        cfg["algorithm"].pop("amp_cfg")
        env = ToyBipedEnv(num_envs=16)
        with contextlib.redirect_stdout(io.StringIO()):
            runner = OnPolicyRunner(env, cfg, log_dir=None, device="cpu")
        obs = env.get_observations()
        logs = []
        for _ in range(2):
            obs = _rollout(runner, env, obs)
            logs.append(runner.alg.update())
        return runner.alg, logs

    old, old_logs = train("PPO")
    new, new_logs = train("warp_biped.learning.ppo_amp:FusedPPO")
    assert type(new) is ppo_amp.FusedPPO
    _assert_same_state(old, new, disc=False)
    for la, lb in zip(old_logs, new_logs):
        for k in la:
            assert lb[k] == pytest.approx(la[k], rel=1e-4, abs=1e-6), k


def test_fused_update_reads_the_host_once():
    """rsl-rl's update reads losses and the KL every mini-batch; the fused one reads its logs once, at the end (on
    the CPU the counter counts what would wait for a GPU: see rollout_checks.count_host_syncs)."""
    counts = {}
    for name in (OLD, FUSED):
        alg, _ = _train(name, iterations=1)
        alg.storage.step = alg.storage.num_transitions_per_env  # the rewound storage still holds the rollout
        with rollout_checks.count_host_syncs() as c:
            alg.update()
        counts[name] = dict(c)
    assert counts[FUSED] == {"torch.tolist": 1}, counts[FUSED]
    assert sum(counts[OLD].values()) >= 3 * 3 * 2, counts[OLD]  # 3 epochs x 2 mini-batches x (3 losses + KL)


# ---------------------------------------------------------------------------- capture modes
class _StandInGraphStep(capture.CapturedStep):
    """CapturedStep whose "graph" replays the step eagerly: the warm-up / capture / replay / retire logic and the
    fused update's capture path (static batches, capturable optimizers, keys) run on the CPU."""

    def _capture(self):
        return _Replay(self.fn)  # a real capture only records: the step runs at its first replay

    def _eager_on_side_stream(self):
        self.fn()


class _Replay:
    def __init__(self, fn):
        self.fn = fn

    def replay(self):
        self.fn()


def test_captured_step_warms_up_captures_once_and_recaptures_when_its_tensors_change():
    calls = []
    key_tensors = [torch.zeros(1)]
    step = _StandInGraphStep(lambda: calls.append(1), "cuda_graph", key=lambda: (tuple(key_tensors), ()), warmup=2)
    for _ in range(5):
        step()
    # 2 warm-up calls, then a capture and its replay, then 2 replays
    assert (step.captures, step.replays, len(calls)) == (1, 3, 5)
    key_tensors[0] = torch.zeros(1)  # e.g. an optimizer state loaded from a checkpoint
    for _ in range(4):
        step()
    assert (step.captures, step.replays, len(calls)) == (2, 5, 9)
    with pytest.raises(ValueError, match="capture mode"):
        capture.CapturedStep(lambda: None, "graphs")


def test_the_last_warm_up_call_runs_under_the_sync_guard(monkeypatch):
    """The eager call just before a capture runs the op sequence the graph records, with the step's lazy set-up
    done: a host sync there raises under `no_host_sync` (torch's sync-debug mode on CUDA), naming the step."""
    guarded, calls = [], []

    @contextlib.contextmanager
    def guard(where):
        guarded.append((where, len(calls)))
        yield

    monkeypatch.setattr(capture, "no_host_sync", guard)

    def my_step():
        calls.append(1)

    step = _StandInGraphStep(my_step, "cuda_graph", warmup=3)
    for _ in range(5):
        step()
    assert len(guarded) == 1 and guarded[0][0].endswith("my_step") and guarded[0][1] == 2, guarded
    with pytest.raises(ValueError, match="at least one warm-up"):
        capture.CapturedStep(my_step, "cuda_graph", warmup=0)


def test_host_reads_sees_reads_inside_other_ops():
    """`capture.host_reads` counts the reads C++ makes inside an op too: torch.normal(mean, std), as
    `Normal.sample` calls it in rsl-rl's `actor(obs, stochastic_output=True)`, checks std >= 0 with `.item()` twice
    (on CUDA two host syncs, and inside a CUDA graph capture an error)."""
    mean, std = torch.zeros(8, 3), torch.ones(3)
    assert capture.host_reads(lambda: torch.normal(mean, std.expand(8, 3))) == {
        "aten::normal > aten::_local_scalar_dense": 2}
    assert capture.host_reads(lambda: torch.zeros(4).normal_()) == {}
    assert capture.host_reads(lambda: bool(torch.ones(2).sum() > 0)) == {
        "aten::is_nonzero > aten::_local_scalar_dense": 1}
    assert capture.host_reads(lambda: torch.arange(4)[torch.arange(4) > 1])  # boolean-mask indexing sizes by data


#: the CPU fused Adam reads each step counter and a tensor learning rate with `.item()` (host memory there: no
#: wait); its CUDA kernel reads them on the device, which the CUDA test checks
_CPU_ADAM = "aten::_fused_adam_ > aten::_local_scalar_dense"


def _device_reads(reads, device="cpu"):
    return {k: v for k, v in reads.items() if not (device == "cpu" and k == _CPU_ADAM)}


@pytest.mark.parametrize("actor", [None, TEACHER], ids=["mlp", "teacher"])
def test_captured_steps_read_nothing_on_the_host(actor):
    """The two functions a CUDA graph records (PPO's mini-batch step, the discriminator's step), run as the
    capture runs them, make no host read of any kind (the profiler sees inside ops); rsl-rl's policy forward, which
    the PPO step replaces, makes two."""
    alg, _ = _train(FUSED, iterations=1, actor=actor)
    assert alg._disc_batch and alg._mb_idx is not None  # the last update's batches: the steps run on them again
    ppo_reads, disc_reads = capture.host_reads(alg._ppo_step), capture.host_reads(alg._disc_step)
    assert _device_reads(ppo_reads) == {} and _device_reads(disc_reads) == {}, (ppo_reads, disc_reads)
    # the exemption covers Adam alone: a read per step counter and one of the learning rate tensor
    assert ppo_reads[_CPU_ADAM] == len(alg.optimizer.state) + 1 > 1
    obs = ppo_amp.TensorDict({k: alg._rollout[f"obs.{k}"][alg._mb_idx] for k in alg._obs_keys},
                             batch_size=[alg._mb_idx.shape[0]])
    assert capture.host_reads(lambda: alg.actor(obs, stochastic_output=True)) == {
        "aten::normal > aten::_local_scalar_dense": 2}


def test_cuda_graph_path_of_the_fused_update_on_cpu_with_a_stand_in_graph(monkeypatch):
    """update_capture='cuda_graph' with CUDA graphs replaced by eager replays: static discriminator batches,
    capturable optimizers and capture keys give the same update, and each step is captured once over three
    updates (nothing in the key changes between updates)."""
    monkeypatch.setattr(ppo_amp, "CapturedStep", _StandInGraphStep)
    monkeypatch.setattr(ppo_amp, "check_capture", lambda mode, device, where: mode)
    old, old_logs = _train(OLD, iterations=3)
    new, new_logs = _train(FUSED, iterations=3, update_capture="cuda_graph")
    _assert_same_state(old, new)
    for la, lb in zip(old_logs, new_logs):
        _assert_same_logs(la, lb)
    assert new.optimizer.param_groups[0]["capturable"] and new.disc_optimizer.param_groups[0]["capturable"]
    assert new._ppo_step_run.captures == 1 and new._ppo_step_run.replays > 0
    assert new._disc_step_run.captures == 1 and new._disc_step_run.replays > 0
    # a graph holds the loss coefficients and the optimizers' float settings as constants: a change retires it
    new.clip_param = 0.1
    new.disc_optimizer.param_groups[0]["weight_decay"] = 1e-4
    for _ in range(2):  # the discriminator's 3 steps an update: its warm-up ends in the second
        new.storage.step = new.storage.num_transitions_per_env  # the rewound storage still holds the rollout
        new.update()
    assert new._ppo_step_run.captures == 2 and new._disc_step_run.captures == 2


def test_compiled_update_matches(capsys):
    """update_capture='compile' (torch.compile of PPO's mini-batch step; the discriminator's stays eager).
    Compiled random draws are not rsl-rl's stream, so both runs reseed before each rollout and each discriminator
    phase. About 15 s on a 2-core CPU, most of it compiling."""
    old, _ = _train(OLD, iterations=2, reseed=True)
    new, new_logs = _train(FUSED, iterations=2, reseed=True, update_capture="compile")
    _assert_same_state(old, new)
    assert new_logs[-1]["amp_loss"] > 0


@pytest.mark.skipif(not torch.cuda.is_available(), reason="CUDA graphs need a CUDA device")
def test_cuda_graph_update_matches_eager_and_rsl_rl_on_cuda():
    """On a GPU: the replayed CUDA graphs give the eager fused update's parameters, and both rsl-rl's update's.
    Reseeded (the graphs' random offsets need not follow the eager stream); FP32 matmuls for the comparison."""
    precision = torch.get_float32_matmul_precision()
    torch.set_float32_matmul_precision("highest")
    try:
        old, _ = _train(OLD, iterations=3, device="cuda", reseed=True)
        eager, _ = _train(FUSED, iterations=3, device="cuda", reseed=True)
        graph, graph_logs = _train(FUSED, iterations=3, device="cuda", reseed=True, update_capture="cuda_graph")
    finally:
        torch.set_float32_matmul_precision(precision)
    assert graph._ppo_step_run.captures == 1 and graph._ppo_step_run.replays > 0
    assert graph._disc_step_run.captures == 1 and graph._disc_step_run.replays > 0
    _assert_same_state(eager, graph)
    _assert_same_state(old, graph, rtol=1e-4, atol=1e-5)
    graph.storage.step = graph.storage.num_transitions_per_env  # a full storage again: the last rollout, re-used
    with rollout_checks.count_host_syncs() as c:
        graph.update()
    # the one log read, which torch's sync-debug mode reports too; nothing else waits for the GPU
    assert c["torch.tolist"] == 1 and set(c) <= {"torch.tolist", "cuda_sync_debug"} and c["cuda_sync_debug"] <= 1, \
        dict(c)
    assert graph_logs[-1]["amp_loss"] > 0


def _sync_sites(fn):
    """Where `fn` makes the host wait for the GPU: torch's sync-debug warnings by the Python line that raised them."""
    import collections
    import warnings

    mode = torch.cuda.get_sync_debug_mode()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        torch.cuda.set_sync_debug_mode("warn")
        try:
            fn()
            torch.cuda.synchronize()
        finally:
            torch.cuda.set_sync_debug_mode(mode)
    return collections.Counter(f"{w.filename}:{w.lineno}" for w in caught if "synchroniz" in str(w.message))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_eager_fused_update_waits_for_the_gpu_once_on_cuda():
    """On a GPU: the steps a graph would record make no host read (no CPU-kernel exemption here: the fused Adam
    reads its counters and learning rate on the device), and a whole eager update waits for the GPU once, at its
    log read; a failure lists the waiting lines."""
    alg, _ = _train(FUSED, iterations=1, device="cuda")
    assert capture.host_reads(alg._ppo_step) == {} and capture.host_reads(alg._disc_step) == {}
    alg.storage.step = alg.storage.num_transitions_per_env
    sites = _sync_sites(alg.update)
    assert sum(sites.values()) == 1 and "learning/logs.py:" in next(iter(sites)), dict(sites)
    with pytest.raises(RuntimeError, match="my step waits for the device"):
        with capture.no_host_sync("my step"):
            torch.ones(1, device="cuda").item()
    assert torch.cuda.get_sync_debug_mode() == 0  # restored


# ---------------------------------------------------------------------------- pieces
def test_static_inputs_hold_one_address_per_name():
    """A source kept and written in place is held as itself; a replaced one is copied into what is held; inference
    and non-contiguous sources are held as contiguous copies, whose flattening (as the update flattens the
    rollout) is a view, never a temporary a graph would read after it is freed."""
    inputs = capture.StaticInputs()
    kept = torch.zeros(3, 4, 2)
    assert inputs.bind("kept", kept) is kept and inputs.bind("kept", kept) is kept
    held = inputs.bind("replaced", torch.ones(3, 4, 2))
    assert inputs.bind("replaced", torch.full((3, 4, 2), 2.0)) is held and bool((held == 2.0).all())
    strided = torch.zeros(4, 3, 2).transpose(0, 1)  # (3, 4, 2), not contiguous
    held = inputs.bind("strided", strided)
    assert held is not strided and held.is_contiguous() and held.flatten(0, 1).data_ptr() == held.data_ptr()
    with torch.inference_mode():
        frozen = torch.ones(3, 4, 2)
    held = inputs.bind("inference", frozen)
    assert not held.is_inference() and held.flatten(0, 1)._base is held
    assert inputs.bind("kept", torch.zeros(5, 4, 2)) is not kept  # a new shape: held anew
    assert len(inputs.held()) == 4


def test_in_place_normalization_is_rsl_rls_arithmetic_without_new_tensors():
    torch.manual_seed(0)
    ref, ours = EmpiricalNormalization(5), EmpiricalNormalization(5)
    assert normalization.adopt(torch.nn.Sequential(ours)) == 1
    assert isinstance(ours, EmpiricalNormalization) and ours.state_dict().keys() == ref.state_dict().keys()
    buffers = {k: v for k, v in ours.named_buffers()}
    for n in (7, 1, 30):
        x = 3.0 * torch.randn(n, 5) + 2.0
        ref.update(x)
        ours.update(x)
        for k, v in ref.state_dict().items():
            assert torch.equal(ours.state_dict()[k], v), k
    assert all(getattr(ours, k) is v for k, v in buffers.items())
    ours.eval()
    ours.update(torch.randn(4, 5))
    assert torch.equal(ours.count, ref.count)  # eval mode: no update, as rsl-rl's


def test_device_side_adam_reads_nothing_and_saves_in_plain_form():
    torch.manual_seed(0)
    p, q = torch.nn.Parameter(torch.randn(4, 3)), torch.nn.Parameter(torch.randn(4, 3))
    plain = torch.optim.Adam([p], lr=1e-3)
    ours = torch.optim.Adam([q], lr=1e-3)
    with torch.no_grad():
        q.copy_(p)
    lr = torch.full((), 5.0)
    make_device_side(ours, lr, capturable=False, where="test")
    assert float(lr) == pytest.approx(1e-3) and ours.param_groups[0]["lr"] is lr
    for _ in range(3):
        g = torch.randn(4, 3)
        p.grad, q.grad = g.clone(), g.clone()
        plain.step()
        with rollout_checks.count_host_syncs() as c:
            ours.step()
        assert not c, dict(c)  # plain Adam reads its CPU step counter with .item() every step
    torch.testing.assert_close(q, p, **TOL)
    saved = plain_state_dict(ours)
    assert isinstance(saved["param_groups"][0]["lr"], float) and saved["param_groups"][0]["fused"] is None
    assert saved["state"][0]["step"].device.type == "cpu" and ours.state[q]["step"] is not saved["state"][0]["step"]
    fresh = torch.optim.Adam([torch.nn.Parameter(q.detach().clone())], lr=0.5)
    fresh.load_state_dict(saved)  # loads as a plain Adam's state
    assert fresh.param_groups[0]["lr"] == pytest.approx(1e-3)
    with pytest.raises(ValueError, match="Adam or AdamW"):
        make_device_side(torch.optim.SGD([q], lr=0.1), lr, False, "algorithm.optimizer")


def test_checkpoints_move_between_the_two_updates(tmp_path):
    """A fused run's checkpoint is a plain one (float learning rate, CPU step counters): rsl-rl's update resumes
    it, and the fused update resumes a plain one with its learning rate."""
    fused, _ = _train(FUSED, iterations=1)
    saved = fused.save()
    assert isinstance(saved["optimizer_state_dict"]["param_groups"][0]["lr"], float)
    old, _ = _train(OLD, iterations=1)
    old.load(saved, None, strict=True)
    assert old.learning_rate == pytest.approx(fused.learning_rate)
    old.storage.step = old.storage.num_transitions_per_env
    old.update()  # plain Adam on the loaded state
    again, _ = _train(FUSED, iterations=1)
    again.load(old.save(), None, strict=True)
    assert float(again._lr) == pytest.approx(old.learning_rate) and again.optimizer.param_groups[0]["lr"] is again._lr
    again.storage.step = again.storage.num_transitions_per_env
    with rollout_checks.count_host_syncs() as c:
        again.update()
    assert dict(c) == {"torch.tolist": 1}, dict(c)  # the loaded CPU counters were moved beside the parameters


def test_unsupported_options_are_clear_errors():
    with pytest.raises(ValueError, match="update_capture must be one of"):
        _train(FUSED, iterations=0, update_capture="graphs")
    with pytest.raises(ValueError, match="'cuda_graph' needs a CUDA device"):
        _train(FUSED, iterations=0, update_capture="cuda_graph")
    with pytest.raises(ValueError, match="latent adaptation"):
        _train(FUSED, iterations=0, update_capture="compile", actor=TEACHER, adaptation_cfg={"coef": 0.5})
    with pytest.raises(ValueError, match="Adam or AdamW"):
        _train(FUSED, iterations=0, optimizer="sgd")
    beta = {"class_name": "MLPModel", "hidden_dims": [32], "distribution_cfg": {"class_name": "BetaDistribution"}}
    with pytest.raises(NotImplementedError, match="Gaussian policies only, got BetaDistribution"):
        _train(FUSED, iterations=0, actor=beta)


def test_train_config_selects_the_update():
    from warp_biped.config import EnvCfg
    from warp_biped.learning.config import TrainCfg
    from warp_biped.learning.rsl_cfg import runner_cfg

    assert runner_cfg(TrainCfg(), EnvCfg())["algorithm"]["class_name"] == OLD  # the default: rsl-rl's update
    tc = TrainCfg(fused_update=True)
    alg = runner_cfg(tc, EnvCfg())["algorithm"]
    assert alg["class_name"] == FUSED and alg["update_capture"] == "none"
    tc.update_capture = "cuda_graph"
    assert runner_cfg(tc, EnvCfg())["algorithm"]["update_capture"] == "cuda_graph"
    tc = TrainCfg(fused_update=False)
    alg = runner_cfg(tc, EnvCfg())["algorithm"]
    assert alg["class_name"] == OLD and "update_capture" not in alg
    assert runner_cfg(TrainCfg(amp_enabled=False, fused_update=True), EnvCfg())["algorithm"]["class_name"] == \
        "warp_biped.learning.ppo_amp:FusedPPO"
    assert runner_cfg(TrainCfg(amp_enabled=False, fused_update=False), EnvCfg())["algorithm"][
        "class_name"] == "PPO"
    for kw, message in (({"update_capture": "graph"}, "TrainCfg.update_capture must be one of"),
                        ({"update_capture": "compile", "fused_update": False}, "needs TrainCfg.fused_update"),
                        ({"fused_update": 1}, "TrainCfg.fused_update must be true or false")):
        with pytest.raises(ValueError, match=message):
            TrainCfg(**kw).validate()
    tc = TrainCfg(update_capture="cuda_graph", fused_update=True)
    tc.adaptation.enabled = True
    with pytest.raises(ValueError, match="latent adaptation"):
        tc.validate()


def test_fused_update_is_an_ampppo():
    alg, _ = _train(FUSED, iterations=0)
    assert isinstance(alg, AMPPPO) and type(alg) is ppo_amp.FusedAMPPPO
