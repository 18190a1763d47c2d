# Sourced by run.sh, seeds.sh and solids.sh from the repository root: the output folders, one thread per
# job, the training budget, the generate (G), train (T) and compare (K) command stems of the issue 12 s.1-3
# CPU experiments, and job NAME "COMMAND" (run with eval, its rc and seconds appended to times.txt).
E=${OUT:-$PWD/outputs/beyond_paper_cpu}; C=$E/cache; R=$E/runs; mkdir -p $E/logs
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 PYTHONUNBUFFERED=1
B=${BUDGET:-480}
G="python -m fluidgan.generate target=raytrace resolution=64 num_sequences=9 cameras_per_frame=2 '+camera.distance=[0.9,3.0]' cache_dir=$C progress=false"
T="python -m fluidgan.train trainer=cpu data.device=cpu data.resolution=64 model.generator.num_downs=6 data.num_sequences=8 data.val_sequences=1 data.batch_size=8 data.cache_dir=$C data.generate_missing=false data.testsets=[] logger=csv callbacks.time_budget.seconds=$B"
K="resolution=64 num_frames=30 device=cpu seed=0 cache_dir=$C latency_repeats=3 progress=false animation=false"
job() { local n=$1; shift; local t0=$(date +%s); eval "$@" > $E/logs/$n.log 2>&1; local rc=$?
  echo "$n rc=$rc $(( $(date +%s) - t0 ))s $(date +%H:%M:%S)" >> $E/times.txt; }
