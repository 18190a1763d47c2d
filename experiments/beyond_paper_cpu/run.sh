#!/bin/bash
# Issue 12 s.1-2 CPU experiments (s.3: solids.sh) at 64x64 (dam_break), two jobs at a time, one thread each.
set -u
cd "$(dirname "$0")/../.."   # the repository root; run inside its venv
. experiments/beyond_paper_cpu/common.sh
ENVS='[procedural:0,procedural:1,procedural:2,procedural:3,procedural:4,procedural:5,exr:6,exr:7]'
job() { # name command... (the jobs files are eval-ed line by line: no second eval here)
  local n=$1; shift; local t0=$(date +%s)
  "$@" > $E/logs/$n.log 2>&1; local rc=$?
  echo "$n rc=$rc $(( $(date +%s) - t0 ))s $(date +%H:%M:%S)" >> $E/times.txt
}
stage() { # runs the jobs of file $1 two at a time
  local line
  while read -r line; do
    while [ "$(jobs -rp | wc -l)" -ge 2 ]; do wait -n; done
    eval "$line" &
  done < $1
  wait
}
cat > $E/gen.jobs <<J
job gen_default $G
job gen_multi $G 'target.environment=$ENVS'
job gen_p100 $G target.environment=procedural:100
job gen_e101 $G target.environment=exr:101
J
cat > $E/train.jobs <<J
job tr_t3 $T +experiment=t3_pix2pix_raytrace hydra.run.dir=$R/t3
job tr_t3fluid $T +experiment=t3_pix2pix_raytrace_fluid hydra.run.dir=$R/t3fluid
job tr_multi $T +experiment=t3_pix2pix_raytrace_multienv hydra.run.dir=$R/multi
job tr_alone_p100 $T +experiment=t3_pix2pix_raytrace_multienv data.target.environment=procedural:100 hydra.run.dir=$R/alone_p100
job tr_alone_e101 $T +experiment=t3_pix2pix_raytrace_multienv data.target.environment=exr:101 hydra.run.dir=$R/alone_e101
J
cat > $E/cmp.jobs <<J
job cmp_fluid python -m fluidgan.compare ckpts=[$R/t3/checkpoints/last.ckpt,$R/t3fluid/checkpoints/last.ckpt] testsets=[consecutive,zoom] $K out=$E/cmp_fluid
job cmp_p100 python -m fluidgan.compare ckpts=[$R/multi/checkpoints/last.ckpt,$R/alone_p100/checkpoints/last.ckpt] environment=procedural:100 testsets=[consecutive] $K out=$E/cmp_p100
job cmp_e101 python -m fluidgan.compare ckpts=[$R/multi/checkpoints/last.ckpt,$R/alone_e101/checkpoints/last.ckpt] environment=exr:101 testsets=[consecutive] $K out=$E/cmp_e101
J
for s in ${STAGES:-gen train cmp}; do echo "stage $s $(date +%H:%M:%S)" >> $E/times.txt; stage $E/$s.jobs; done
echo "all done $(date +%H:%M:%S)" >> $E/times.txt
