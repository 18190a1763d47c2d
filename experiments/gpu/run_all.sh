#!/usr/bin/env bash
# Runs every GPU check and benchmark of one group on the device host, each under its own time limit,
# and packs all outputs into $OUT/gpu_<group>.tgz (the device returns at most 8 files).
#   bash experiments/gpu/run_all.sh A    # warp: sim, scenes, impostors, ray tracing, data, pytest -m gpu
#   bash experiments/gpu/run_all.sh B    # torch: networks, training, real-time pass
#   STEPS="sim data" bash experiments/gpu/run_all.sh A1   # chosen steps, results in $OUT/gpu_A1.tgz
set -uo pipefail
group=${1:?group A or B}
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1 PYOPENGL_PLATFORM=egl
# warp's CPU JIT (stripped from the offline bundle) travels separately, for CPU-vs-CUDA parity checks
if [[ -f .gpu/warp-clang.so.zst && ! -f /tmp/site/warp/bin/warp-clang.so ]]; then
  .gpu/bin/zstd -q -dc .gpu/warp-clang.so.zst > /tmp/site/warp/bin/warp-clang.so
fi
res=/tmp/gpu_results/$group; mkdir -p "$res"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$res/gpu.txt" 2>&1
python3 -c "import torch, warp; print('torch', torch.__version__, 'warp', warp.__version__, torch.cuda.get_device_name(0))" | tee -a "$res/gpu.txt"
step() {  # name limit_s command...
  local name=$1 lim=$2; shift 2
  local t0=$SECONDS
  echo "=== $name (limit ${lim}s)"
  timeout "$lim" "$@" > "$res/$name.log" 2>&1
  local rc=$?
  echo "$name rc=$rc wall=$((SECONDS - t0))s" | tee -a "$res/summary.txt"
  tail -n 25 "$res/$name.log"
}
for name in ${STEPS:-$( [[ $group == A ]] && echo sim render_impostor render_trace data data_read scenes pytest_gpu || echo networks train realtime )}; do
  case $name in
    sim) step sim 120 python3 experiments/gpu/sim.py --out "$res/sim" ;;
    render_impostor) step render_impostor 80 python3 experiments/gpu/render_impostor.py --out "$res/render_impostor" ;;
    render_trace) step render_trace 120 python3 experiments/gpu/render_trace.py --out "$res/render_trace" ;;
    data) step data 90 python3 experiments/gpu/data.py --out "$res/data" --budget-s 70 ;;
    data_read) step data_read 120 python3 experiments/gpu/data_read.py --out "$res/data_read" ;;
    scenes) step scenes 45 python3 experiments/gpu/scenes.py --out "$res/scenes" --max-wall 15 ;;
    pytest_gpu) step pytest_gpu 60 python3 -m pytest -q -m gpu -p no:cacheprovider tests/test_impostor.py tests/test_realtime.py tests/test_sim_gpu.py ;;
    networks) step networks 120 python3 experiments/gpu/networks.py --out "$res/networks" --budget-s 60 --compile-models resnet_9blocks ;;
    train) step train 200 python3 experiments/gpu/train.py --out "$res/train" --budget-s 170 ;;
    realtime) step realtime 180 python3 experiments/gpu/realtime.py --out "$res/realtime" ;;
    *) echo "unknown step $name" ;;
  esac
done
tar czf "$OUT/gpu_$group.tgz" -C /tmp/gpu_results "$group"
echo "=== summary"; cat "$res/summary.txt"
