# python -m fluidgan.bench suite=train : training images/s, Lightning modules vs a reference-style
# loop, with a table of steps (fluidgan/benchmarks/train.py). GPU: suite.device=cuda:0
name: train
device: cpu               # cpu: the tiny sizes.cpu; cuda:N: the paper's networks (sizes.cuda)
tag: null                 # out folder suffix; null: cpu, or bench_<card> (e.g. bench_h100)
out: null                 # null: ${experiments_dir}/train_<tag>
experiments_dir: experiments  # library callers; the bench app writes outputs/bench unless record=true
models: [cyclegan, pix2pix]
budget_s: null            # total seconds of the plan; null: sizes.<cpu|cuda>.budget_s. A configuration
                          # whose estimate no longer fits gets a "skipped (budget)" row
config_budget_s: null     # timed seconds per configuration after the warm-up; null: sizes.<kind>
overhead_s: null          # budgeted setup + warm-up per configuration; null: sizes.<kind>
compile_cost_s: 50        # budgeted compile time of a torch.compile configuration
max_steps: 50             # at most this many timed steps per configuration
reference_print_freq: 100 # the reference logs (float() of every loss) every 100 images
seed: 0
sizes:
  cpu:                    # tiny: the whole CPU suite runs in well under a minute
    resolutions: [32]
    batches:              # per model, one list per resolution; the first entry is 1
      cyclegan: [[1, 4]]
      pix2pix: [[1, 4]]
    ngf: 8
    n_blocks: 2
    num_downs: 5
    warmup_steps: 1
    threads: 1            # torch CPU threads (1: steady timings on a shared machine)
    budget_s: 50
    config_budget_s: 0.3
    overhead_s: 1.5
    compile: false        # inductor on CPU needs a C++ toolchain and minutes
  cuda:                   # the paper's networks
    resolutions: [512, 256]
    batches:
      cyclegan: [[1, 4, 8], [1, 16]]     # at 512, at 256 (six ResNet passes per step: memory)
      pix2pix: [[1, 8, 16], [1, 32]]
    ngf: 64
    n_blocks: 9
    num_downs: 8          # unet_256 (at 512 its bottleneck is 2x2)
    warmup_steps: 3
    threads: null         # torch's default
    budget_s: 125         # + ~10 s start-up: fits a 150 s GPU slot
    config_budget_s: 0.75
    overhead_s: 2.5
    compile: true         # one row per model at the best batch at 512, if the budget allows
command: python -m fluidgan.bench suite=train record=true
