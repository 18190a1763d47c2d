# Procedural pairs (fluidgan/data/synthetic.py): blurred blobs (B) and their noisy dropout (A); tests, fast_dev_run.
_target_: fluidgan.data.synthetic.SyntheticPairDataModule
resolution: 32
num_train: 16
num_val: 4
batch_size: 2
num_workers: 0
paired: true
seed: ${seed}
discard_probability: 0.5
fixed_pair: false
target: normals
