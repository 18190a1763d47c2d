# What the apps print besides their own lines: warp's banner and module-load lines only with
# verbose=true, and each Lightning log line once (Hydra's logging prints it; Lightning's own copy off).
"""Every app calls ``configure(cfg.verbose)`` first (conf: ``verbose: false``)::

    python -m fluidgan.generate verbose=true    # warp's initialisation banner and module loads shown
"""
from __future__ import annotations

import logging
import sys

LIGHTNING_LOGGERS = ("lightning", "lightning.pytorch", "lightning.fabric")


def configure(verbose: bool = False) -> None:
    """Warp's log threshold: info (banner, "Module ... load" lines) when `verbose`, else warnings
    and errors only; takes effect for messages after the call (warp initialises on first use).
    Where the root logger has handlers (Hydra's console and file), the stream handlers Lightning
    attaches to its own loggers are removed and those loggers propagate, so each line is printed
    once and still reaches the run's log file. Lightning loggers created later are untouched."""
    import warp as wp  # lazy: warp (~0.3 s) only for the apps, not for importing this module

    if hasattr(wp, "LOG_WARNING"):  # warp >= 1.20
        wp.config.log_level = wp.LOG_INFO if verbose else wp.LOG_WARNING
    else:  # warp 1.19 (the offline GPU bundle)
        wp.config.quiet = not verbose
    if not logging.getLogger().handlers or "lightning" not in sys.modules:
        return
    for name in LIGHTNING_LOGGERS:
        logger = logging.getLogger(name)
        for h in list(logger.handlers):
            if type(h) is logging.StreamHandler:
                logger.removeHandler(h)
        logger.propagate = True
