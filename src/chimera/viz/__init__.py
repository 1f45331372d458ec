"""Visualization: rerun-sdk live logging behind a null-object interface."""

from chimera.viz.visualizer import NullVisualizer, RerunVisualizer, make_visualizer

__all__ = ["NullVisualizer", "RerunVisualizer", "make_visualizer"]
