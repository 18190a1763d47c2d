#!/usr/bin/env bash
# Waits (up to $1 s) for experiments/gpu/results.py running detached under /tmp/R, then packs what it
# has into $OUT: results.tgz.part-* (reports, logs, grids; no cache, no checkpoints) and the fp16 weights
# (weights.tar.part-*, 15 MB parts). Used by the device calls of one lease:
#   bash .gpu/install.sh && ... (setsid python3 experiments/gpu/results.py --out /tmp/R &); bash experiments/gpu/results_wait.sh 500
limit=${1:-560}; R=${R:-/tmp/R}; t0=$SECONDS
while (( SECONDS - t0 < limit )); do
  grep -q DONE "$R/status.txt" 2>/dev/null && break
  sleep 10
done
cat "$R/status.txt" 2>/dev/null
nvidia-smi --query-gpu=name,memory.used,utilization.gpu --format=csv,noheader 2>/dev/null
# fallback weights: the generator of every best checkpoint as fp16, should the export step have failed
if [[ -f $R/ckpts.json && ! -d $R/weights ]]; then
  python3 - "$R" <<'PY'
import json, sys, torch
from pathlib import Path
R = Path(sys.argv[1]); (R / "weights_raw").mkdir(exist_ok=True)
for name, c in json.loads((R / "ckpts.json").read_text()).items():
    sd = torch.load(c, map_location="cpu", weights_only=True)["state_dict"]
    g = {k: v.half() if v.is_floating_point() else v for k, v in sd.items() if k.startswith(("generator.", "G_A."))}
    torch.save(g, R / "weights_raw" / f"{name}.pt")
PY
fi
mkdir -p "$OUT"
tar czf - -C "$R" --exclude=./cache --exclude='*.ckpt' --exclude=./weights --exclude=./weights_raw . 2>/dev/null \
  | split -b 15M - "$OUT/results.tgz.part-"
if [[ -d $R/weights || -d $R/weights_raw ]]; then
  (cd "$R" && tar cf - $(ls -d weights weights_raw 2>/dev/null)) | split -b 15M - "$OUT/weights.tar.part-"
fi
ls -la "$OUT"
