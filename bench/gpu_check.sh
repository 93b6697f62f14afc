#!/usr/bin/env bash
# Which device EGL renders on, the generator's frames/s at 640x360 and at GFIE's 1920x1080, and,
# where CUDA is available to torch, the paper preset's training for a fixed budget.
#
#   bash bench/gpu_check.sh [N]        N frames at 640x360 (default 120), N/4 at 1920x1080
#
# Training (bench/gpu_train_check.py): with TRAIN_ROOT=DATA (a GFIE-layout folder, e.g. the
# default 5000-frame dataset) and a CUDA device, the paper's two stages run TRAIN_STEPS steps
# each (default 200), in float32 and with bf16 + channels-last, and print samples/s and the
# test metrics; without TRAIN_ROOT or CUDA that part says why it is skipped.
#
# On a machine with an NVIDIA GPU the generator renders there by itself (see
# synthgaze.render.platform.choose_egl_device; EGL_DEVICE_ID or CUDA_VISIBLE_DEVICES choose
# among several). Without one it says "no GPU found", measures the CPU fallback (Mesa's
# llvmpipe) the same way, and exits 0. It prints one JSON line per resolution (the figures
# of bench/bench_generate.py --json: ratio_whole_to_bare, whole_steady_fps, bare_fps, ...)
# and a summary. Python: $PYTHON, else .venv/bin/python, else python3. Exit status 0, or
# that of the first failing step.
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-}"
if [ -z "$PY" ]; then
    if [ -x .venv/bin/python ]; then PY=.venv/bin/python; else PY=python3; fi
fi
N="${1:-120}"
case "$N" in ''|*[!0-9]*) echo "gpu_check.sh: N must be a whole number of frames, got '$N'" >&2; exit 2;; esac
N_GFIE=$(( N / 4 > 8 ? N / 4 : 8 ))
WORKERS="${WORKERS:-$("$PY" -c 'import os; print(len(os.sched_getaffinity(0)))')}"

echo "== GPUs seen by the driver"
if command -v nvidia-smi >/dev/null 2>&1; then
    nvidia-smi -L || echo "nvidia-smi failed"
else
    echo "no nvidia-smi on this machine"
fi

echo "== EGL devices and the one a Renderer uses"
GPU=$(PYOPENGL_PLATFORM=egl "$PY" - <<'EOF'
import os
import sys

from synthgaze.render.egl_probe import NVIDIA_EXTENSION, choose_egl_device, egl_devices

devices = egl_devices()
for i, (_, ext) in enumerate(devices):
    kind = "NVIDIA" if NVIDIA_EXTENSION in ext.split() else "other (Mesa llvmpipe is the software one)"
    print(f"  EGL device {i}: {kind}; {ext}", file=sys.stderr)
index, reason = choose_egl_device([ext for _, ext in devices], dict(os.environ))
from synthgaze.render import Renderer  # noqa: E402 (after the platform is set)

with Renderer(64, 36, "egl") as r:
    print(f"  renders on {r.device}: {r.gl_renderer}", file=sys.stderr)
    gpu = bool(devices) and NVIDIA_EXTENSION in devices[index][1].split()
print("yes" if gpu else "no")
EOF
)
if [ "$GPU" = "yes" ]; then
    echo "GPU found: EGL renders on the NVIDIA GPU"
else
    echo "no GPU found: EGL renders on the CPU (llvmpipe); measuring that fallback"
fi

summary=()
for spec in "640x360 $N" "1920x1080 $N_GFIE"; do
    set -- $spec
    echo "== generate.py vs its bare render loop at $1, $2 frames, $WORKERS processes"
    line=$("$PY" bench/bench_generate.py --n "$2" --workers "$WORKERS" --resolution "$1" --gl egl --stages 0 \
        --json | "$PY" -c 'import json, sys; print(json.dumps(json.load(sys.stdin)))')
    echo "$line"
    summary+=("$(FIGURES="$line" "$PY" - <<'EOF'
import json
import os

f = json.loads(os.environ["FIGURES"])
w, h = f["resolution"]
print(f"{w}x{h}: {f['egl_device']} ({f['gl_renderer']}): whole command {f['whole_steady_fps']:.1f} frames/s "
      f"steady, bare render loop {f['bare_fps']:.1f} frames/s, ratio {f['ratio_whole_to_bare']:.2f} "
      f"(CPU {f['ratio_whole_to_bare_cpu']:.2f}); first frame after {f['time_to_first_frame_s']:.1f} s")
EOF
)")
done
echo "== summary (GPU: $GPU)"
printf '%s\n' "${summary[@]}"

echo "== the paper preset's training on the GPU (bench/gpu_train_check.py)"
if [ -z "${TRAIN_ROOT:-}" ]; then
    echo "skipped: set TRAIN_ROOT=DATA (e.g. data/synthgaze from python generate.py --n 5000)"
else
    "$PY" bench/gpu_train_check.py --root "$TRAIN_ROOT" --steps "${TRAIN_STEPS:-200}"
fi
