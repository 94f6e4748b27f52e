"""Evaluation of trained policies, under the `eval` and `play` CLIs:

    protocol       EvalCfg and the env, commands and heading hold of every evaluation rollout
    rollouts       the Table II cells of a terrain, the push test, the Fig. 3/4 traces
    metrics        Succ / Acc and the other per-cell numbers, the paper's Table II, the markdown table
    report         `run`: the requested parts, their log lines, table.md / results.json / plots on disk
    plots          the Fig. 3 / Fig. 4 PNGs
    playback       robots walking a policy side by side, rendered to a video (`play`)
    render         MuJoCo offscreen frames of the robots (GL set-up and its fallback)
    stick_figures  the matplotlib fallback renderer
    video          frames to .gif / .mp4

Nothing is imported here: each module is imported on its own (render must come before anything imports MuJoCo).
"""
