# Recursively ray-traced target (fluidgan.render.raytrace): tone-mapped sRGB for training, linear HDR
# radiance kept in the cache. Every key is hashed into the cache address; further raytrace keyword
# arguments (light_direction, min_throughput, ...) may be added here and are passed through.
kind: raytrace
iso_level: 0.5
method: exact
max_depth: 4
environment: default     # a name (default | procedural:<k> | exr:<k> | file:<path>, fluidgan/render/environments.py)
                         # or a list of names: each sample renders under one, drawn from its identity
keep_radiance: true
ior: 1.33
absorption: [0.45, 0.09, 0.06]
refraction: true
fluid_color: [0.1, 0.3, 0.5]
exposure: 1.0
