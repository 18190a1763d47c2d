#!/bin/bash
# Issue 12 s.3 (+ s.1 on a mesh scene) CPU experiment at 64x64 on falling_body (after run.sh: one job at a time here)
set -u
cd "$(dirname "$0")/../.."   # the repository root; run inside its venv
E=${OUT:-$PWD/outputs/beyond_paper_cpu}; C=$E/cache; R=$E/runs
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 PYTHONUNBUFFERED=1
B=${BUDGET:-480}
G="python -m fluidgan.generate scene=falling_body target=raytrace resolution=64 num_sequences=9 cameras_per_frame=2 '+camera.distance=[0.9,3.0]' cache_dir=$C progress=false"
T="python -m fluidgan.train trainer=cpu data.device=cpu data.resolution=64 model.generator.num_downs=6 data.num_sequences=8 data.val_sequences=1 data.batch_size=8 data.cache_dir=$C data.generate_missing=false data.testsets=[] logger=csv callbacks.time_budget.seconds=$B"
job() { local n=$1; shift; local t0=$(date +%s); eval "$@" > $E/logs/$n.log 2>&1; local rc=$?
  echo "$n rc=$rc $(( $(date +%s) - t0 ))s $(date +%H:%M:%S)" >> $E/times.txt; }
echo "solids start $(date +%H:%M:%S)" >> $E/times.txt
job s_gen_plain "$G"                       # simulates (and writes the frame cache) once
job s_gen_mesh "$G input.meshes=true" & job s_gen_bg "$G input.meshes=true background_meshes=true" & wait
job s_tr_mesh "$T +experiment=t3_pix2pix_raytrace_solids hydra.run.dir=$R/s_mesh" &
job s_tr_plain "$T +experiment=t3_pix2pix_raytrace_solids data.input.meshes=false model.in_channels=6 hydra.run.dir=$R/s_plain" &
job s_tr_fluid "$T +experiment=t3_pix2pix_raytrace_solids_fluid hydra.run.dir=$R/s_fluid" &
wait
job s_cmp "python -m fluidgan.compare ckpts=[$R/s_mesh/checkpoints/last.ckpt,$R/s_plain/checkpoints/last.ckpt,$R/s_fluid/checkpoints/last.ckpt] scene=falling_body testsets=[falling_body] resolution=64 num_frames=30 device=cpu seed=0 cache_dir=$C latency_repeats=3 progress=false out=$E/cmp_solids"
echo "solids done $(date +%H:%M:%S)" >> $E/times.txt
