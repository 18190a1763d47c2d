# Input checks shared by every public constructor and app config: typed, finite, in range, named.
# Each helper returns the value converted (float, int, tuple) or raises an error naming the parameter.
"""Validation at the boundary where a value enters (constructors, app configs).

    from fluidgan.validate import number, integer, vector, device, check_memory
    spacing = number(cfg["spacing"], "spacing", gt=0)          # "spacing must be a number, got 'abc'"
    seed = integer(cfg["seed"], "seed", ge=0)                  # 1.5 -> "seed must be an integer, got 1.5"
    eye = vector(eye, "Camera.eye")                            # inf -> "Camera.eye[0] must be finite"
    dev = device("cuda:0")                                     # "no CUDA device; use device=cpu"
    check_memory(n * 256, "Scene: 1e12 fluid particles", "raise spacing")

Nothing is clamped or rounded: a bool is not a number, 1.5 is not an integer, "3" is not a number
(a Hydra override `spacing=abc` arrives as a string). `error` picks the exception class (a
ValueError subclass such as fluidgan.sim.errors.SceneError); the default is ConfigError.

Memory: `memory_limit()` is FLUIDGAN_MEMORY_LIMIT (bytes, or with a unit: 8GiB, 500MB, 2e9) when set,
else 80 % of the physical memory; `check_memory` refuses an estimate above it before anything is
allocated, with the estimate, the limit and how to change either.
"""
from __future__ import annotations

import contextlib
import math
import numbers
import os
import re
import sys
from collections.abc import Iterable
from pathlib import Path


class ConfigError(ValueError):
    """A parameter of a constructor or an app config has the wrong type or value."""


class MemoryLimitError(ConfigError, MemoryError):
    """The estimated memory of a scene or an image exceeds `memory_limit()`."""


def _is_number(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def number(value, name: str, *, gt=None, ge=None, lt=None, le=None, finite: bool = True,
           none: bool = False, error=ConfigError) -> float | None:
    """`value` as a float: a real number (not a bool, not a string), finite unless finite=False, and
    within the bounds given (gt: >, ge: >=, lt: <, le: <=). none=True lets None through."""
    if value is None and none:
        return None
    if hasattr(value, "item") and getattr(value, "ndim", 1) == 0:  # numpy / torch scalar
        value = value.item()
    if not _is_number(value):
        got = f"the string {value!r}" if isinstance(value, str) else f"{value!r} ({type(value).__name__})"
        raise error(f"{name} must be a number, got {got}")
    v = float(value)
    if math.isnan(v) or (finite and math.isinf(v)):
        raise error(f"{name} must be a finite number, got {value!r}")
    for bound, ok, word in ((gt, lambda b: v > b, ">"), (ge, lambda b: v >= b, ">="),
                            (lt, lambda b: v < b, "<"), (le, lambda b: v <= b, "<=")):
        if bound is not None and not ok(bound):
            raise error(f"{name} must be {word} {bound}, got {value!r}")
    return v


def integer(value, name: str, *, ge=None, le=None, none: bool = False, error=ConfigError) -> int | None:
    """`value` as an int: an integer (or an integral float such as 2.0), never a bool, a string or a
    fraction (1.5 is refused, not truncated), within [ge, le] when given."""
    if value is None and none:
        return None
    if hasattr(value, "item") and getattr(value, "ndim", 1) == 0:
        value = value.item()
    if isinstance(value, bool) or not _is_number(value):
        got = f"the string {value!r}" if isinstance(value, str) else f"{value!r} ({type(value).__name__})"
        raise error(f"{name} must be an integer, got {got}")
    if isinstance(value, numbers.Integral):
        v = int(value)
    else:
        f = float(value)
        if not math.isfinite(f) or f != int(f):
            raise error(f"{name} must be an integer, got {value!r}")
        v = int(f)
    if ge is not None and v < ge:
        raise error(f"{name} must be >= {ge}, got {value!r}")
    if le is not None and v > le:
        raise error(f"{name} must be <= {le}, got {value!r}")
    return v


def vector(value, name: str, n: int = 3, error=ConfigError, **bounds) -> tuple[float, ...]:
    """`value` as a tuple of `n` finite floats (each checked as `number`, named name[i])."""
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") and not hasattr(value, "__iter__"):
        raise error(f"{name} must be {n} numbers, got {value!r}")
    items = list(value.tolist() if hasattr(value, "tolist") else value)
    if len(items) != n:
        raise error(f"{name} must be {n} numbers, got {len(items)}: {value!r}")
    return tuple(number(x, f"{name}[{i}]", error=error, **bounds) for i, x in enumerate(items))


def boolean(value, name: str, error=ConfigError) -> bool:
    if hasattr(value, "item") and getattr(value, "ndim", 1) == 0:
        value = value.item()
    if not isinstance(value, bool):
        raise error(f"{name} must be true or false, got {value!r}")
    return value


def choice(value, name: str, options: Iterable, error=ConfigError):
    options = list(options)
    if value not in options:
        raise error(f"{name} must be one of {options}, got {value!r}")
    return value


def choices(values, name: str, options: Iterable, error=ConfigError) -> list:
    """A list whose every entry is one of `options` (the unknown entries are named)."""
    if isinstance(values, (str, bytes)) or not hasattr(values, "__iter__"):
        raise error(f"{name} must be a list of {list(options)}, got {values!r}")
    values, options = list(values), list(options)
    unknown = [v for v in values if v not in options]
    if unknown:
        raise error(f"{name} has unknown entries {unknown}; expected entries of {options}")
    return values


def resolution(value, name: str = "resolution", error=ConfigError) -> tuple[int, int]:
    """(width, height) from an int (square) or a [width, height] pair of integers >= 1."""
    if hasattr(value, "__iter__") and not isinstance(value, (str, bytes)):
        items = list(value)
        if len(items) != 2:
            raise error(f"{name} must be an int or [width, height], got {value!r}")
        return (integer(items[0], f"{name}[0] (width)", ge=1, error=error),
                integer(items[1], f"{name}[1] (height)", ge=1, error=error))
    w = integer(value, name, ge=1, error=error)
    return w, w


_DEVICE = re.compile(r"^(cpu|cuda)(?::(\d+))?$")


def device(value, name: str = "device", error=ConfigError, present: bool = True) -> str:
    """"cpu", "cuda" or "cuda:N", with that CUDA device present ("no CUDA device; use device=cpu";
    present=False checks the spelling only, for a setting that may never be used)."""
    m = _DEVICE.match(value) if isinstance(value, str) else None
    if m is None or (m.group(1) == "cpu" and m.group(2) is not None):
        raise error(f"{name} must be 'cpu', 'cuda' or 'cuda:N', got {value!r}")
    if m.group(1) == "cuda" and present:
        count = cuda_device_count()
        if count == 0:
            raise error(f"{name}={value}: no CUDA device; use {name}=cpu")
        k = int(m.group(2) or 0)
        if k >= count:
            raise error(f"{name}={value}: no such CUDA device; this machine has {count} "
                        f"(cuda:0..cuda:{count - 1}); use one of them or {name}=cpu")
    return value


def cuda_device_count() -> int:
    try:
        import torch  # lazy: torch (~1 s); validate is imported by torch-free modules (fluidgan.sim, fluidgan.train)

        return int(torch.cuda.device_count())
    except Exception:  # noqa: BLE001 - no torch / no driver: no device
        return 0


def existing_file(path, name: str, error=FileNotFoundError) -> Path:
    """`path` as a Path of an existing regular file; else an error naming the parameter and path."""
    if not isinstance(path, (str, os.PathLike)) or not str(path):
        raise ConfigError(f"{name} must be a file path, got {path!r}")
    p = Path(path)
    if not p.is_file():
        why = "is a directory" if p.is_dir() else "does not exist"
        raise error(f"{name}: {os.fspath(path)!r} {why}")
    return p


# --- memory ------------------------------------------------------------------------------------
_UNITS = {"": 1, "b": 1, "k": 1e3, "kb": 1e3, "m": 1e6, "mb": 1e6, "g": 1e9, "gb": 1e9, "t": 1e12,
          "tb": 1e12, "kib": 2 ** 10, "mib": 2 ** 20, "gib": 2 ** 30, "tib": 2 ** 40}


def parse_bytes(text: str, name: str = "FLUIDGAN_MEMORY_LIMIT") -> int:
    m = re.fullmatch(r"\s*([0-9.eE+]+)\s*([A-Za-z]*)\s*", str(text))
    if m is None or m.group(2).lower() not in _UNITS:
        raise ConfigError(f"{name} must be a byte count such as 8GiB, 500MB or 2e9, got {text!r}")
    try:
        return int(float(m.group(1)) * _UNITS[m.group(2).lower()])
    except ValueError:
        raise ConfigError(f"{name} must be a byte count such as 8GiB, 500MB or 2e9, got {text!r}") from None


def memory_limit() -> int:
    """Bytes one scene or image may take: FLUIDGAN_MEMORY_LIMIT, else 80 % of physical memory."""
    env = os.environ.get("FLUIDGAN_MEMORY_LIMIT")
    if env:
        return parse_bytes(env)
    try:
        return int(0.8 * os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return 16 * 2 ** 30


def format_bytes(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(n) < 1024 or unit == "PiB":
            return f"{n:.3g} {unit}"
        n /= 1024
    return f"{n:.3g} PiB"


def check_memory(nbytes: float, what: str, fix: str, error=MemoryLimitError) -> None:
    """Refuse `what` when its estimated `nbytes` exceed `memory_limit()`: the error gives the
    estimate, the limit, `fix` and how to raise the limit."""
    limit = memory_limit()
    if not math.isfinite(nbytes) or nbytes > limit:
        raise error(f"{what} would need about {format_bytes(nbytes)}, over the memory limit of "
                    f"{format_bytes(limit)}: {fix} (or raise FLUIDGAN_MEMORY_LIMIT)")


@contextlib.contextmanager
def app_errors(app: str, *kinds: type[BaseException]):
    """In an app's main: a ConfigError (or one of `kinds`) ends the run with its message on stderr,
    `<app>: error: ...`, and exit status 2, without a traceback; anything else propagates."""
    try:
        yield
    except (ConfigError, *kinds) as e:
        print(f"{app}: error: {e}", file=sys.stderr, flush=True)
        raise SystemExit(2) from None


def network_resolution(net, width: int, height: int, name: str, error=ConfigError) -> None:
    """Refuse a (width, height) the image network `net` (a torch.nn.Module) cannot take, by one
    forward pass of zeros (1, C, height, width) in eval mode, C the in_channels of its first Conv2d:
    the error names `name`, the resolution and what the network requires."""
    import torch  # lazy: torch (~1 s); only this check needs it, and its caller has loaded torch already

    first = next((m for m in net.modules() if isinstance(m, torch.nn.Conv2d)), None)
    p = next(net.parameters(), None)
    x = torch.zeros(1, first.in_channels if first is not None else 3, int(height), int(width),
                    device=p.device if p is not None else "cpu",
                    dtype=p.dtype if p is not None and p.is_floating_point() else torch.float32)
    was = net.training
    net.eval()
    try:
        with torch.no_grad():
            net(x)
    except (ValueError, RuntimeError) as e:
        raise error(f"{name} cannot take resolution {width}x{height}: {str(e).splitlines()[0]}") from None
    finally:
        net.train(was)
