"""Loop-closure detection (Kimera-LCD): ORB bag-of-words retrieval with geometric verification
(names load on first use)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from chimera.core.lazy import lazy_exports

if TYPE_CHECKING:
    from chimera.lcd.config import LoopClosureConfig
    from chimera.lcd.detector import LoopClosure, LoopClosureDetector
    from chimera.lcd.evaluation import LoopScores, loop_scores, view_overlap
    from chimera.lcd.rgbd import RgbdFolder, RgbdLoopDetector
    from chimera.lcd.vocabulary import BowDatabase, Vocabulary, bow_score, default_vocabulary

_WHERE = {
    "BowDatabase": "vocabulary",
    "LoopClosure": "detector",
    "LoopClosureConfig": "config",
    "LoopClosureDetector": "detector",
    "LoopScores": "evaluation",
    "RgbdFolder": "rgbd",
    "RgbdLoopDetector": "rgbd",
    "Vocabulary": "vocabulary",
    "bow_score": "vocabulary",
    "default_vocabulary": "vocabulary",
    "loop_scores": "evaluation",
    "view_overlap": "evaluation",
}

__all__ = [
    "BowDatabase",
    "LoopClosure",
    "LoopClosureConfig",
    "LoopClosureDetector",
    "LoopScores",
    "RgbdFolder",
    "RgbdLoopDetector",
    "Vocabulary",
    "bow_score",
    "default_vocabulary",
    "loop_scores",
    "view_overlap",
]
__getattr__, __dir__ = lazy_exports(__name__, _WHERE)
