# Stochastic impostor settings (fluidgan.render.render_impostors); conf/render_frame.yaml uses them.
discard_probability: 0.5  # each fragment is kept with probability 1 - discard_probability
hash: pcg                 # pcg: integer hash, bit-identical CPU/CUDA | gold: the paper's float gold noise
iso_level: 0.5            # metaball iso level T; an isolated particle is a sphere of radius R/2 at 0.5
