# python -m fluidgan.bench suite=realtime : real-time frame stage table (fluidgan/benchmarks/realtime.py)
name: realtime
device: cpu               # the device under test: cpu runs sizes.cpu, cuda:N sizes.cuda
devices: ["${..device}"]  # the devices measured, by default `device`; [cpu,cuda:0]: both in one run
size: null                # tiny | cpu | cuda; null: cpu on the CPU, cuda on a GPU (for every device of `devices`)
tag: null                 # out folder <experiments_dir>/realtime_<tag>; null: the size on the CPU, the card (h100) on CUDA
paths:                    # the frame pipelines a size lists (benchmarks/realtime.py Path); one row each
  host:                   # the frame before issue 11: host impostor (numpy out, copied back in), torch shading
    positions: numpy
    shading_impl: torch
    network_impl: reference
    cuda_graphs: true     # here: the network pass alone as a CUDA graph, as the pre-issue-11 frame ran it
  device:                 # device-resident frame (warp impostor into torch), torch shading, one CUDA graph
    positions: device
    shading_impl: torch
    network_impl: reference
    cuda_graphs: true
  fused:                  # + the fused warp shading kernel and the fused-instance-norm ResNet (U-Net: as trained)
    positions: device
    shading_impl: fused
    network_impl: fused
    cuda_graphs: true
  compiled:               # + torch.compile of the network (the fused ResNet; the U-Net as trained)
    positions: device
    shading_impl: fused
    network_impl: compiled
    cuda_graphs: true
  eager_tf32:             # baseline row: the reference architecture's eager pass, fp32 (cuDNN TF32 as torch defaults)
    positions: device
    shading_impl: torch
    network_impl: reference
    cuda_graphs: false
    precision: fp32       # a path's own precision replaces the size's list
    networks: [resnet9]   # and runs only for these networks
compile_mode: default     # torch.compile mode of the compiled path (fluidgan.models.fast_resnet.COMPILE_MODES)
cudnn_benchmark: true     # CUDA: let cuDNN time its convolution algorithms per (fixed) shape, for every path alike
sizes:
  tiny:                   # tests: seconds on one core; random compact networks (resnet<blocks>/<ngf>, unet<downs>/<ngf>)
    networks: [resnet2/4, unet5/4]
    resolutions: [32]
    particles: [300]
    precisions: [fp32]
    paths: [host, device, fused]
    frames: 2
    warmup: 1
    threads: 1
    cpu_reference: true   # max_abs_diff_cpu_fp32 per row: the frame against the CPU fp32 eager frame
  cpu:                    # tiny-sized real networks: a minute on one core
    networks: ["pretrained:t1_pix2pix_normals_128", resnet9/16]
    resolutions: [128]
    particles: [1000]
    precisions: [fp32]
    paths: [host, device, fused]
    frames: 5
    warmup: 1
    threads: 1
    cpu_reference: true
  cuda:                   # issue 11 s.2 goals: median of >= 200 frames
    networks: ["pretrained:t1_pix2pix_normals_128", unet8, resnet9]
    # 1080p: impostor and shading at 1920x1080; the network input padded (centred, edge pixels replicated) to
    # the next multiple of its size: 1920x1152 for the 7-down pretrained U-Net, 2048x1280 for unet8 (256),
    # none for the ResNet (4); the net_width/net_height columns say which
    resolutions: [512, [1920, 1080]]
    particles: [250047]
    precisions: [bf16]
    paths: [host, device, fused, compiled, eager_tf32]
    frames: 200
    warmup: 5
    threads: null
    cpu_reference: true
experiments_dir: experiments
command: python -m fluidgan.bench suite=realtime
