# python -m fluidgan.bench suite=realtime : real-time frame stage table (fluidgan/benchmarks/realtime.py)
name: realtime
tag: null                 # out folder experiments/realtime_<tag>; null: cpu
devices: [cpu, "cuda:0"]  # cuda:0 is skipped when absent
sizes:
  cpu:                    # tiny: seconds on one core
    networks: ["pretrained:t1_pix2pix_normals_128"]
    resolutions: [128]
    particles: [1000]
    precision: fp32
    frames: 5
    warmup: 1
    threads: 1
  cuda:                   # issue 11 s.2 goals: median of >= 200 frames
    networks: ["pretrained:t1_pix2pix_normals_128", unet8, resnet9]
    resolutions: [512, [1920, 1080]]   # 1080p: impostor and shading at 1920x1080, the U-Net input padded to 1920x1152
    particles: [29791, 250047]
    precision: bf16
    frames: 200
    warmup: 5
    threads: null
experiments_dir: experiments
command: python -m fluidgan.bench suite=realtime
