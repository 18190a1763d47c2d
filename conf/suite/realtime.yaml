# python -m fluidgan.bench suite=realtime : real-time frame stage table (fluidgan/benchmarks/realtime.py)
name: realtime
device: cpu               # the device under test: cpu runs sizes.cpu, cuda:N sizes.cuda
devices: ["${..device}"]  # the devices measured, by default `device`; [cpu,cuda:0]: both in one run
tag: null                 # out folder <experiments_dir>/realtime_<tag>; null: cpu, or the card (h100) for a CUDA device
sizes:
  cpu:                    # tiny: seconds on one core
    networks: ["pretrained:t1_pix2pix_normals_128"]
    resolutions: [128]
    particles: [1000]
    precisions: [fp32]
    frames: 5
    warmup: 1
    threads: 1
    cpu_reference: true   # max_abs_diff_cpu_fp32 per row: the frame against the CPU fp32 eager frame
  cuda:                   # issue 11 s.2 goals: median of >= 200 frames
    networks: ["pretrained:t1_pix2pix_normals_128", unet8, resnet9]
    resolutions: [512, [1920, 1080]]   # 1080p: impostor and shading at 1920x1080, the U-Net input padded to 1920x1152
    particles: [29791, 250047]
    precisions: [bf16, fp32]
    frames: 200
    warmup: 5
    threads: null
    cpu_reference: true
experiments_dir: experiments
command: python -m fluidgan.bench suite=realtime
