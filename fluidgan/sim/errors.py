# Errors the simulator raises: bad scene input before the first step (SceneError) and a solver
# blow-up during the run (SimulationDiverged), each naming what went wrong and the setting to change.
from __future__ import annotations


class SceneError(ValueError):
    """The scene cannot be simulated as given (empty, overlapping, outside the domain, open mesh,
    non-positive spacing or duration). Raised before the first step."""


class SimulationDiverged(RuntimeError):
    """The solver left its stable range: NaN/inf, a particle faster than `SolverSettings.max_speed`,
    or an adaptive step below `SolverSettings.min_dt`.

    Attributes: step (substep index), time (s), particle (fluid particle index or -1), reason (str),
    setting (name of the SolverSettings field to change)."""

    def __init__(self, reason: str, *, step: int, time: float, particle: int, setting: str, hint: str = ""):
        self.reason, self.step, self.time, self.particle, self.setting = reason, step, time, particle, setting
        msg = (f"simulation diverged at substep {step}, t={time:.6g} s, particle {particle}: {reason}; "
               f"change SolverSettings.{setting}")
        if hint:
            msg += f" ({hint})"
        super().__init__(msg)
