"""tools/warp_cache_aot.py: the envs it builds load every Warp module that training (teacher and student, plane and
rough), eval (every terrain it reports) and play load, so a GPU machine given its cache compiles none of them.
Modules whose CUDA build hashes differ from the CPU's (tile kernels) are outside what a CPU can check; the GPU
machine's own compiles come back through tools/train_job.sh (warpcache_gpu.tgz)."""

import torch


def _module_ids(tool) -> set[str]:
    return {m.get_module_identifier(block_dim=m.options["block_dim"]) for m in tool.loaded_modules()}


def test_the_aot_targets_load_every_module_of_train_eval_and_play(load_tool, tmp_path):
    from warp_biped import train
    from warp_biped.evaluation.metrics import TABLE_TERRAINS
    from warp_biped.evaluation.protocol import EvalCfg, make_eval_env

    tool = load_tool("warp_cache_aot")
    tool.build_envs(list(tool.TARGETS))
    cached = _module_ids(tool)
    assert len(cached) > 30, "the env, Newton's contacts and mujoco_warp's solver"
    tiny = ["--num_envs", "4", "--num_steps_per_env", "2", "--max_iterations", "1", "--device", "cpu"]
    for task in ("flat", "rough"):
        train.train(train.parse_args([*tiny, "--task", task, "--log_root", str(tmp_path / task)]))
    teacher = next((tmp_path / "rough" / "a1_biped").iterdir()) / "model_0.pt"
    train.train(train.parse_args([*tiny, "--stage", "student", "--teacher", str(teacher),
                                  "--log_root", str(tmp_path / "student")]))
    for terrain in (*TABLE_TERRAINS, "plane", "flat", "stepping_stones_gaps"):  # eval's cells and extras, play's
        env = make_eval_env(terrain, 2, 0.2, 1.0, EvalCfg(device="cpu"))
        for _ in range(2):
            env.step(torch.zeros(env.num_envs, env.num_actions))
    missing = _module_ids(tool) - cached
    assert not missing, f"modules a GPU machine would compile: {sorted(missing)}; add their envs to build_envs"
