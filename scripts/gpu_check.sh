#!/usr/bin/env bash
# The GPU path, checked on a CUDA machine: every model's inference (raw cloud to grasps, ms
# per shape: `l2g-exp bench infer`) and training step (steps and shapes per second against
# the authors' 3.1 shapes/s: `l2g-exp bench step`), at the paper profile's network sizes.
# Training runs the network's pass in bf16 autocast on CUDA and the losses in float32
# (l2g.device.bf16_forward): the step timing is of that pass, and a 10-step training run of
# l2g and gpnet on DEVICE must give finite losses (train.txt).
#
#   bash scripts/gpu_check.sh              on a machine with CUDA (torch==2.13.0 from PyPI
#                                          is the CUDA build there; `make venv` installs it)
#
# It makes the smoke profile's data first (`l2g-exp repro --profile smoke`, a few minutes)
# for the training views, unless L2G_GPU_DATA names a data root that has them. Results go to
# $OUT (default gpu-check/): infer.json, step.json, train.txt and summary.txt (printed).
# Settings: L2G_GPU_DEVICE (cuda; cpu runs the same on the CPU, to try the script),
# L2G_GPU_PROFILE (paper: the network sizes timed), L2G_GPU_VIEWS (5 clouds per bench
# object), L2G_GPU_STEPS (20 timed training steps after 5 untimed).
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-gpu-check}
DEVICE=${L2G_GPU_DEVICE:-cuda}
PROFILE=${L2G_GPU_PROFILE:-paper}
VIEWS=${L2G_GPU_VIEWS:-5}
STEPS=${L2G_GPU_STEPS:-20}
export DVC_NO_ANALYTICS=1 MLFLOW_DISABLE_TELEMETRY=true DO_NOT_TRACK=true
[ -x .venv/bin/l2g-exp ] || make venv
BIN=$PWD/.venv/bin
mkdir -p "$OUT"

"$BIN/python" - "$DEVICE" <<'EOF'
import sys

import torch

device = sys.argv[1]
gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "no CUDA device"
print(f"torch {torch.__version__} (CUDA {torch.version.cuda}), {gpu}; timing on {device}")
if device.startswith("cuda") and not torch.cuda.is_available():
    sys.exit("gpu_check: no CUDA device here (L2G_GPU_DEVICE=cpu runs the script on the CPU)")
EOF

DATA=${L2G_GPU_DATA:-}
if [ -z "$DATA" ]; then
  PATH="$BIN:$PATH" "$BIN/l2g-exp" repro --profile smoke
  DATA=data/profiles/smoke
fi

# the timed profile's networks on the smoke data's training views, on DEVICE
"$BIN/python" - "$PROFILE" "$DEVICE" "$OUT/timed.yaml" <<'EOF'
import sys

import yaml

from l2g.config import load_params, profile_path

profile, device, out = sys.argv[1:]
overlay = {} if profile == "default" else yaml.safe_load(profile_path("params.yaml", profile).read_text())
overlay.setdefault("train", {})["device"] = device
overlay["profile"] = f"gpu-check-{profile}"
overlay["paths"] = {"data": "data/profiles/gpu-check", "reports": "reports/profiles/gpu-check"}
load_params("params.yaml")  # the base exists and reads
with open(out, "w") as f:
    yaml.safe_dump(overlay, f, sort_keys=False)
EOF

"$BIN/l2g-exp" bench infer --profile "$OUT/timed.yaml" --device "$DEVICE" --views "$VIEWS" \
  --json > "$OUT/infer.json"
"$BIN/l2g-exp" bench step --profile "$OUT/timed.yaml" --data-root "$DATA" --steps "$STEPS" \
  --warmup 5 --json > "$OUT/step.json"

# a short training run of each network on DEVICE (bf16 autocast on CUDA): finite losses
"$BIN/python" - "$OUT/timed.yaml" "$DATA" "$OUT" <<'EOF' | tee "$OUT/train.txt"
import dataclasses
import math
import sys
from pathlib import Path

from l2g.params import load_config
from l2g.training.train import train

profile, data, out = sys.argv[1:]
cfg = load_config("params.yaml", profile)
short = dataclasses.replace(cfg.train, steps=10, log_every=1, checkpoint_every=10)
cfg = dataclasses.replace(cfg, train=short)
for name in ("l2g", "gpnet"):
    result = train(cfg, name, 0, Path(data), Path(out) / "train" / name, progress=False)
    losses = [row["loss"] for row in result.history]
    if not all(math.isfinite(v) for v in losses):
        sys.exit(f"gpu_check: {name} on {result.report['device']}: a loss is not finite: {losses}")
    print(f"{name} on {result.report['device']}: 10 steps, loss {losses[0]:.3f} -> {losses[-1]:.3f}")
EOF

"$BIN/python" - "$OUT" <<'EOF' | tee "$OUT/summary.txt"
import json
import sys
from pathlib import Path

out = Path(sys.argv[1])
infer = json.loads((out / "infer.json").read_text())
step = json.loads((out / "step.json").read_text())
AUTHORS = 3.1  # shapes a second, the authors' L2G training (about 1 minute an epoch of 196)
print(f"{'model':<18} {'infer ms/shape':>15} {'step ms':>9} {'shapes/s':>9} {'x authors':>10}")
for name in sorted(set(infer) | set(step)):
    ms = infer.get(name, {}).get("median_ms")
    s = step.get(name)
    per_s = 1000.0 * s["batch_size"] / s["step_ms"] if s else None
    cells = [f"{ms:15.2f}" if ms is not None else f"{'-':>15}",
             f"{s['step_ms']:9.1f}" if s else f"{'-':>9}",
             f"{per_s:9.1f}" if per_s else f"{'-':>9}",
             f"{per_s / AUTHORS:10.1f}" if per_s else f"{'-':>10}"]
    print(f"{name:<18} " + " ".join(cells))
EOF
