# Counter-based per-fragment random numbers for stochastic impostors: the PCG integer hash (exact on
# every device) and Cerisano's float "gold noise" the paper used (PAPER.md section 3.3).
from __future__ import annotations

import warp as wp

# Integer-only arithmetic with wrap-around; identical bits on CPU and CUDA.
wp.set_module_options({"fuse_fp": False, "enable_backward": False})

HASHES = ("pcg", "gold")
HASH_IDS = {"pcg": 0, "gold": 1}
GOLD_PHI = 1.61803398874989484820459  # Cerisano's PHI constant
UNIT_BITS = 24  # a hash is turned into an integer uniform in [0, 2^24)


PCG_MUL = wp.constant(wp.uint32(747796405))
PCG_INC = wp.constant(wp.uint32(2891336453))  # > 2^31: typed constant, not an int literal
PCG_XSH = wp.constant(wp.uint32(277803737))


@wp.func
def pcg_hash(v: wp.uint32) -> wp.uint32:
    """PCG-RXS-M-XS 32-bit hash (Jarzynski & Olano 2020, "Hash Functions for GPU Rendering")."""
    state = v * PCG_MUL + PCG_INC
    word = ((state >> ((state >> wp.uint32(28)) + wp.uint32(4))) ^ state) * PCG_XSH
    return (word >> wp.uint32(22)) ^ word


@wp.func
def particle_key(seed: wp.uint32, particle: wp.uint32) -> wp.uint32:
    """Per-(seed, particle) hash, nested as pcg(particle + pcg(seed))."""
    return pcg_hash(particle + pcg_hash(seed))


@wp.func
def fragment_unit24(key: wp.uint32, pixel: wp.uint32) -> wp.int32:
    """Uniform integer in [0, 2^24) for (particle key, pixel index) with the PCG hash."""
    return wp.int32(pcg_hash(pixel + key) >> wp.uint32(8))


@wp.func
def gold_noise(x: float, y: float, seed: float) -> float:
    """Cerisano's gold noise fract(tan(distance(xy*PHI, xy)*seed)*xy.x), in [0, 1).
    Float-based with tan(): CPU and CUDA may differ in the last bits (not bit-identical)."""
    xy = wp.vec2(x, y)
    v = wp.tan(wp.length(xy * float(GOLD_PHI) - xy) * seed) * x
    return v - wp.floor(v)


@wp.func
def gold_seed(key: wp.uint32) -> float:
    """Per-particle float seed in [1, 2) for gold noise, drawn from the particle key."""
    return 1.0 + float(wp.int32(key >> wp.uint32(8))) * (1.0 / 16777216.0)


def discard_threshold(discard_probability: float) -> int:
    """Integer threshold t in [0, 2^24]: a fragment is kept when its 24-bit uniform u >= t, so the keep
    probability is exactly 1 - t / 2^24 (t = round(p 2^24))."""
    p = float(discard_probability)
    if not (0.0 <= p <= 1.0):
        raise ValueError(f"discard_probability must be in [0, 1], got {discard_probability!r}")
    return int(round(p * (1 << UNIT_BITS)))
