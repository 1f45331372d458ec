"""SE-Sync: certifiably correct pose-graph optimization (Rosen, Carlone, Bandeira, Leonard)."""

from chimera.pgo.sesync.problem import SESyncProblem
from chimera.pgo.sesync.solver import SESyncOptions, SESyncOutput, solve_sesync

__all__ = ["SESyncOptions", "SESyncOutput", "SESyncProblem", "solve_sesync"]
