"""The benchmark functions of tools/bench_kernels.py, one module per subject; each registers itself by name."""
