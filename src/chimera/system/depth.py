"""Where the map's depth comes from, chosen in one place for every command: the dataset's
``depth0`` images (:class:`RawDepth`) or dense stereo on cam0/cam1 (:class:`StereoDepth`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from chimera.errors import DataError
from chimera.io.euroc import EurocDataset, StereoFrame
from chimera.semantics.config import MappingConfig
from chimera.semantics.dense_stereo import DepthFrame, RawDepth, StereoDepth

SYNTH_INFO_NAME = "chimera_synth.json"  # = chimera.datasets.generate.INFO_NAME (no cv2 import)


@dataclass
class DepthSource:
    """A frame's depth (with its rays, labels and intensity), or None when it has none."""

    name: Literal["depth0", "stereo"]
    compute: RawDepth | StereoDepth
    description: str = ""  # what the depth is, for outputs and reports

    def __call__(self, frame: StereoFrame, semantic: bool) -> DepthFrame | None:
        labels = frame.semantic if semantic else None
        if isinstance(self.compute, StereoDepth):
            return self.compute(frame.left, frame.right, labels)
        depth = frame.depth
        return None if depth is None else self.compute(depth, labels, frame.left)


def make_depth_source(
    dataset: EurocDataset, source: Literal["auto", "depth0", "stereo"], config: MappingConfig
) -> DepthSource:
    """``auto``: depth0 when the dataset has it, else dense stereo.

    A ``chimera synth`` dataset's depth0 is the renderer's exact depth: the description says
    "ground-truth depth" so no figure fused from it passes for a stereo-inertial result.
    """
    if source == "auto":
        source = "depth0" if dataset.has_depth else "stereo"
    if source == "stereo":
        stereo = StereoDepth(dataset.cam0, dataset.cam1, config)
        return DepthSource("stereo", stereo, "dense stereo (cam0/cam1)")
    if not dataset.has_depth:
        raise DataError(
            "dataset has no depth0 (use --depth stereo, or system.depth_source auto or stereo)",
            dataset.root / "mav0",
        )
    synthetic = (dataset.root / SYNTH_INFO_NAME).is_file()
    what = "ground-truth depth (synthetic renderer)" if synthetic else "depth camera"
    return DepthSource("depth0", RawDepth(dataset.cam0), f"depth0: {what}")
