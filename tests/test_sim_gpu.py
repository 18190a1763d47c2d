# CPU / CUDA parity of the WCSPH solver (gpu marker; skipped without a CUDA device): the same dam
# break agrees in mean density and centre of mass within 1 % after 1 s.
import numpy as np
import pytest
import warp as wp

from fluidgan.sim import FluidBox, Scene, simulate

wp.config.quiet = True
pytestmark = pytest.mark.gpu


@pytest.mark.skipif(not wp.is_cuda_available(), reason="needs cuda:0")
def test_cpu_cuda_parity_after_one_second():
    scene = Scene(domain=((0, 0, 0), (0.6, 0.4, 0.15)), fluids=[FluidBox((0, 0, 0), (0.2, 0.3, 0.15))], spacing=0.025)
    last = {dev: list(simulate(scene, duration=1.0, fps=5, device=dev))[-1] for dev in ("cpu", "cuda:0")}
    a, b = last["cpu"], last["cuda:0"]
    assert a.num_particles == b.num_particles
    assert abs(b.densities.mean() - a.densities.mean()) / a.densities.mean() <= 0.01
    com_a, com_b = a.positions.astype(np.float64).mean(0), b.positions.astype(np.float64).mean(0)
    assert np.all(np.abs(com_b - com_a) <= 0.01 * np.abs(com_a))
