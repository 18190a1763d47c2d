# Errors the simulator raises: bad scene input before the first step (SceneError) and a solver
# blow-up during the run (SimulationDiverged), each naming what went wrong and the setting to change.
from __future__ import annotations


class SceneError(ValueError):
    """The scene cannot be simulated as given (empty, overlapping, outside the domain, open mesh,
    non-positive spacing or duration). Raised before the first step."""


class SimulationDiverged(RuntimeError):
    """The solver left its stable range: NaN/inf, a particle faster than `SolverSettings.max_speed`,
    an adaptive step below `SolverSettings.min_dt`, or (subclass `CompressionExceeded`) a mean
    compression above `SolverSettings.max_compression`.

    Attributes: step (substep index), time (s), particle (fluid particle index or -1), reason (str),
    setting (name of the SolverSettings field to change, or None when the input state is at fault:
    a NaN put into the solver's arrays is not a CFL problem)."""

    def __init__(self, reason: str, *, step: int, time: float, particle: int, setting: str | None, hint: str = ""):
        self.reason, self.step, self.time, self.particle, self.setting = reason, step, time, particle, setting
        msg = f"{self.what} at substep {step}, t={time:.6g} s, particle {particle}: {reason}; "
        msg += (f"change SolverSettings.{setting}" if setting else
                "the input state is at fault, not a solver setting")
        if hint:
            msg += f" ({hint})"
        super().__init__(msg)

    what = "simulation diverged"


class CompressionExceeded(SimulationDiverged):
    """The mean compression of the fluid exceeds `SolverSettings.max_compression`: the fluid is too
    soft for the scene (setting ``stiffness``). Attribute ``compression``: the measured mean."""

    what = "fluid too compressible"

    def __init__(self, reason: str, *, compression: float, **kw):
        self.compression = compression
        super().__init__(reason, **kw)


class CompressionWarning(UserWarning):
    """Mean compression above `SolverSettings.max_compression` with compression_action="warn"."""
