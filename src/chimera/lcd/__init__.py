"""Loop-closure detection (Kimera-LCD): ORB bag-of-words retrieval with geometric verification."""

from chimera.lcd.config import LoopClosureConfig
from chimera.lcd.detector import LoopClosure, LoopClosureDetector
from chimera.lcd.vocabulary import BowDatabase, Vocabulary, bow_score, default_vocabulary

__all__ = [
    "BowDatabase",
    "LoopClosure",
    "LoopClosureConfig",
    "LoopClosureDetector",
    "Vocabulary",
    "bow_score",
    "default_vocabulary",
]
