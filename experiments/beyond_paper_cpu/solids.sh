#!/bin/bash
# Issue 12 s.3 (+ s.1 on a mesh scene) CPU experiment at 64x64 on falling_body (after run.sh: one job at a time here)
set -u
cd "$(dirname "$0")/../.."   # the repository root; run inside its venv
. experiments/beyond_paper_cpu/common.sh
G="$G scene=falling_body"
echo "solids start $(date +%H:%M:%S)" >> $E/times.txt
job s_gen_plain "$G"                       # simulates (and writes the frame cache) once
job s_gen_mesh "$G input.meshes=true" & job s_gen_bg "$G input.meshes=true background_meshes=true" & wait
job s_tr_mesh "$T +experiment=t3_pix2pix_raytrace_solids hydra.run.dir=$R/s_mesh" &
job s_tr_plain "$T +experiment=t3_pix2pix_raytrace_solids data.input.meshes=false model.in_channels=6 hydra.run.dir=$R/s_plain" &
job s_tr_fluid "$T +experiment=t3_pix2pix_raytrace_solids_fluid hydra.run.dir=$R/s_fluid" &
wait
job s_cmp "python -m fluidgan.compare ckpts=[$R/s_mesh/checkpoints/last.ckpt,$R/s_plain/checkpoints/last.ckpt,$R/s_fluid/checkpoints/last.ckpt] scene=falling_body testsets=[falling_body] resolution=64 num_frames=30 device=cpu seed=0 cache_dir=$C latency_repeats=3 progress=false out=$E/cmp_solids"
echo "solids done $(date +%H:%M:%S)" >> $E/times.txt
