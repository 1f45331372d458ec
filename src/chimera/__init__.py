"""Chimera: metric-semantic visual-inertial SLAM in Python.

Stages (one sub-package each, data flowing one way): ``io`` and ``datasets`` → ``vio`` →
``mesher`` / ``lcd`` → ``pgo`` (with ``gnc``) → ``semantics``; ``eval`` and ``viz`` read them all.
"""

__version__ = "0.1.0"
