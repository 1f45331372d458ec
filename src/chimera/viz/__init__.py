"""Visualization: rerun-sdk live logging behind a null-object interface (names load on first
use)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from chimera.core.lazy import lazy_exports

if TYPE_CHECKING:
    from chimera.viz.visualizer import NullVisualizer, RerunVisualizer, make_visualizer

_WHERE = {
    "NullVisualizer": "visualizer",
    "RerunVisualizer": "visualizer",
    "make_visualizer": "visualizer",
}

__all__ = [
    "NullVisualizer",
    "RerunVisualizer",
    "make_visualizer",
]
__getattr__, __dir__ = lazy_exports(__name__, _WHERE)
