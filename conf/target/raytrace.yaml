# Recursively ray-traced target: tone-mapped sRGB for training, linear HDR radiance kept in the cache.
kind: raytrace
iso_level: 0.5
max_depth: 4
environment: default
keep_radiance: true
