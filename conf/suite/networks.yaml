# python -m fluidgan.bench suite=networks : generator inference ms per frame per precision, memory format,
# CUDA graph and torch.compile, beside each variant's error against fp32 (fluidgan/benchmarks/networks.py)
name: networks
device: cpu               # the device under test: cpu | cuda:N
size: null                # tiny | cpu | cuda; null: cpu on the CPU, cuda on a GPU
tag: null                 # out folder <experiments_dir>/networks_<tag>; null: the size on the CPU, the card (h100) on a GPU
seed: 0
networks:                 # label -> conf/model/generator/<generator>.yaml with these keys over it
  resnet_9blocks: {generator: resnet_9blocks}               # the paper's CycleGAN generator
  resnet_6blocks: {generator: resnet_6blocks}
  resnet_9blocks_resize: {generator: resnet_9blocks, upsample: resize}
  unet_256: {generator: unet_256}                           # the paper's Pix2Pix generator
  unet_512: {generator: unet_512}
  unet_compact: {generator: unet_compact}                   # shipped T1/T2
  unet_compact_bg: {generator: unet_compact, input_nc: 6}   # shipped T3: impostor + background channels
  resnet_compact: {generator: resnet_compact}               # shipped CycleGAN T1
variants:                 # name -> arithmetic and execution (benchmarks/networks.py Variant)
  fp32: {precision: fp32}                                   # strict fp32, TF32 off: the error reference
  tf32: {precision: fp32, tf32: true}
  bf16: {precision: bf16}
  fp16: {precision: fp16}
  bf16_cl: {precision: bf16, channels_last: true}
  bf16_cl_compile: {precision: bf16, channels_last: true, compile: true}
  fp32_cl_graph: {precision: fp32, channels_last: true, cuda_graph: true}   # as fluidgan.realtime runs it
  bf16_cl_graph: {precision: bf16, channels_last: true, cuda_graph: true}
sizes:
  tiny:                   # tests: seconds on one core
    shrink: {ngf: 4, n_blocks: 1, num_downs: 5}   # set on the generators that have the key
    groups:
      - {networks: [resnet_9blocks, unet_compact, unet_compact_bg], resolutions: [64, [80, 45]],
         variants: [fp32, bf16, bf16_cl]}
    warmup: 1
    iters: 3
    threads: 1
    budget_s: 60
  cpu:                    # the shipped and the paper's networks at 256 on one core (a few minutes)
    shrink: null
    groups:
      - {networks: [unet_compact, resnet_compact, unet_256, resnet_9blocks], resolutions: [256],
         variants: [fp32, bf16, bf16_cl]}
    warmup: 1
    iters: 5
    threads: 1
    budget_s: 600
  cuda:
    shrink: null
    groups:
      # precision and memory format at 512 (the former experiments/gpu/networks.py)
      - {networks: [resnet_9blocks, resnet_6blocks, resnet_9blocks_resize, unet_256, unet_512],
         resolutions: [512], variants: [fp32, tf32, bf16, fp16, bf16_cl]}
      - {networks: [resnet_9blocks], resolutions: [512], variants: [bf16_cl_compile]}
      # shipped against paper networks as the real-time pass runs them (the former nets_latency.py)
      - {networks: [unet_compact, unet_compact_bg, resnet_compact, unet_256, resnet_9blocks],
         resolutions: [256, 512, [1920, 1080]], variants: [fp32_cl_graph, bf16_cl_graph]}
    warmup: 10
    iters: 100
    threads: null
    budget_s: 300         # rows not started by then are "skipped (budget)"
experiments_dir: experiments  # library callers; the bench app writes outputs/bench unless record=true
command: python -m fluidgan.bench suite=networks record=true
