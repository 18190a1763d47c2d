"""Resting DFSPH column after a damped settling phase (issue 10 s.2/s.3): DFSPH substeps with v *= exp(-rate dt)
for `settle` simulated seconds, then velocities zeroed and the clock reset to 0; the run that follows is
measured as experiments/sim_rest_cpu/rest.py measures it (peak speed / sqrt(gH) over every frame after 0.1 s,
and over 1-2 s). A scratch study of the settling phase, not a solver feature (yet). One line per run:

    python experiments/sim_rest_cpu/settle.py 8,0.5,1e-6                       # settle s, rate 1/s, nu m^2/s
    python experiments/sim_rest_cpu/settle.py 8,0.5,1e-6,height=0.24,dx=0.02   # + geometry / SolverSettings
    python experiments/sim_rest_cpu/settle.py 20,0.5,0.01,height=2,dx=0.05,max_dt=0.002
"""
import ast
import sys
import time

import numpy as np
import warp as wp

from fluidgan.sim import FluidBox, Scene, SolverSettings
from fluidgan.sim.solver import Solver

G = 9.81


def run(settle_s, rate, nu, width=0.2, height=0.25, dx=0.025, duration=2.0, fps=20, extra=None):
    wp.config.quiet = True
    scene = Scene(domain=((0, 0, 0), (width, height + 0.1, width)), fluids=[FluidBox((0, 0, 0), (width, height, width))],
                  spacing=dx, settings=SolverSettings(solver="dfsph", kinematic_viscosity=nu, **(extra or {})))
    s = Solver(scene)
    t0, steps = time.time(), 0
    while s.time < settle_s:
        t = s.time
        s.substep_to(settle_s)
        s.v.assign(s.v.numpy() * np.exp(-rate * (s.time - t)))
        steps += 1
    left = np.linalg.norm(s.v.numpy(), axis=1).max() / np.sqrt(G * height)
    s.v.zero_()
    s.time, s.v_max = 0.0, 0.0
    speeds = []
    for k in range(1, int(round(duration * fps)) + 1):
        s.step_to(k / fps)
        speeds.append(np.linalg.norm(s.v.numpy(), axis=1).max() / np.sqrt(G * height))
    sp = np.array(speeds)
    after = sp[int(0.1 * fps):]
    print(f"settle {settle_s} s, rate {rate}/s, nu {nu}, H {height}, dx {dx}, {extra or {}}: {steps} settle substeps "
          f"(left {100 * left:.2f} %), peak after 0.1 s {100 * after.max():.2f} % at "
          f"{(int(0.1 * fps) + after.argmax() + 1) / fps:.2f} s, 1-2 s {100 * sp[fps:].max(initial=0.0):.2f} %, "
          f"wall {time.time() - t0:.1f} s", flush=True)


if __name__ == "__main__":
    for arg in sys.argv[1:]:
        head, *rest = arg.split(",")[:3], arg.split(",")[3:]
        kw = dict(kv.split("=", 1) for kv in rest[0])
        geo = {k: float(kw.pop(k)) for k in ("height", "dx", "duration") if k in kw}
        run(*map(float, head), extra={k: ast.literal_eval(v) for k, v in kw.items()}, **geo)
