# Replay per-frame particle files of another simulator: scene=particle_files scene.path=<dir or glob>
_target_: datagen.particle_files.ParticleFiles
path: ???
spacing: null           # null = mean nearest-neighbour distance of the first frame
support_radius: null    # null = 2 * spacing
domain: null            # null = data bounds padded by support_radius
fps: 30.0
num_frames: null        # null = every file
allow_varying_count: false
