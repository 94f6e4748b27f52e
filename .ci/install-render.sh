#!/usr/bin/env bash
# Headless rendering for warp_biped.play / warp_biped.evaluation.render and tests/test_render.py: MuJoCo's offscreen
# renderer through OSMesa (software GL: no display, no GPU). Debian/Ubuntu; needs root (or sudo).
set -euo pipefail
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
$SUDO apt-get update
$SUDO apt-get install -y --no-install-recommends libosmesa6
# warp_biped.evaluation.render selects OSMesa itself when MUJOCO_GL is unset (set MUJOCO_GL=egl to use EGL instead).
