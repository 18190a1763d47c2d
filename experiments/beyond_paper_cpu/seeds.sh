#!/bin/bash
# Second training seed of the issue 12 s.1 and s.2 comparisons (same caches, budget, settings; seed=1).
set -u
cd "$(dirname "$0")/../.."   # the repository root; run inside its venv
E=${OUT:-$PWD/outputs/beyond_paper_cpu}; C=$E/cache; R=$E/runs
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 PYTHONUNBUFFERED=1
B=${BUDGET:-480}
T="python -m fluidgan.train trainer=cpu data.device=cpu data.resolution=64 model.generator.num_downs=6 data.num_sequences=8 data.val_sequences=1 data.batch_size=8 data.cache_dir=$C data.generate_missing=false data.testsets=[] logger=csv callbacks.time_budget.seconds=$B seed=1"
K="resolution=64 num_frames=30 device=cpu seed=0 cache_dir=$C latency_repeats=3 progress=false animation=false"
job() { local n=$1; shift; local t0=$(date +%s); eval "$@" > $E/logs/$n.log 2>&1; local rc=$?
  echo "$n rc=$rc $(( $(date +%s) - t0 ))s $(date +%H:%M:%S)" >> $E/times.txt; }
echo "seeds start $(date +%H:%M:%S)" >> $E/times.txt
job s1_tr_t3 "$T +experiment=t3_pix2pix_raytrace hydra.run.dir=$R/s1_t3" &
job s1_tr_t3fluid "$T +experiment=t3_pix2pix_raytrace_fluid hydra.run.dir=$R/s1_t3fluid" &
wait
job s1_tr_multi "$T +experiment=t3_pix2pix_raytrace_multienv hydra.run.dir=$R/s1_multi" &
job s1_tr_alone_p100 "$T +experiment=t3_pix2pix_raytrace_multienv data.target.environment=procedural:100 hydra.run.dir=$R/s1_alone_p100" &
job s1_tr_alone_e101 "$T +experiment=t3_pix2pix_raytrace_multienv data.target.environment=exr:101 hydra.run.dir=$R/s1_alone_e101" &
wait
job s1_cmp_fluid "python -m fluidgan.compare ckpts=[$R/s1_t3/checkpoints/last.ckpt,$R/s1_t3fluid/checkpoints/last.ckpt] testsets=[consecutive,zoom] $K out=$E/s1_cmp_fluid"
job s1_cmp_p100 "python -m fluidgan.compare ckpts=[$R/s1_multi/checkpoints/last.ckpt,$R/s1_alone_p100/checkpoints/last.ckpt] environment=procedural:100 testsets=[consecutive] $K out=$E/s1_cmp_p100"
job s1_cmp_e101 "python -m fluidgan.compare ckpts=[$R/s1_multi/checkpoints/last.ckpt,$R/s1_alone_e101/checkpoints/last.ckpt] environment=exr:101 testsets=[consecutive] $K out=$E/s1_cmp_e101"
echo "seeds done $(date +%H:%M:%S)" >> $E/times.txt
