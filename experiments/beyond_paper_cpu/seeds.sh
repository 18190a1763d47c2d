#!/bin/bash
# Second training seed of the issue 12 s.1 and s.2 comparisons (same caches, budget, settings; seed=1).
set -u
cd "$(dirname "$0")/../.."   # the repository root; run inside its venv
. experiments/beyond_paper_cpu/common.sh
T="$T seed=1"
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
