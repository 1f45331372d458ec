"""``EurocDataset.decode_ahead``: the left images decoded in a thread from the start are the
very images a frame decodes itself, each handed over once, errors included; frames the reader
skips let their images go; a fork waits for the image being decoded."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from chimera.errors import DataError
from chimera.io import euroc
from chimera.io.euroc import EurocDataset
from tiny_euroc import write_tiny_euroc


@pytest.fixture
def root(tmp_path: Path) -> Path:
    write_tiny_euroc(tmp_path / "tiny", n_frames=8)
    return tmp_path / "tiny"


def test_decoded_ahead_images_are_the_frames_own(root: Path) -> None:
    plain = EurocDataset.open(root)
    ds = EurocDataset.open(root)
    ds.decode_ahead(5)
    for ahead in list(ds._ahead.values()):
        ahead.result()  # all five decoded before the first frame is asked for
    for k in range(len(ds)):
        f = ds.frame(k)
        assert (f._left_ahead is not None) == (k < 5)
        np.testing.assert_array_equal(f.left, plain.frame(k).left)
        assert f._left_ahead is None  # handed over, not kept
    assert ds._ahead == {}
    assert ds.frame(2)._left_ahead is None  # once only: asked again, the frame decodes itself


def test_skipped_frames_are_let_go_and_errors_surface_on_access(root: Path) -> None:
    bad = sorted((root / "mav0" / "cam0" / "data").glob("*.png"))[4]
    bad.write_bytes(b"not a png")
    ds = EurocDataset.open(root)
    ds.decode_ahead(6)
    for ahead in list(ds._ahead.values()):
        ahead.exception()
    f = ds.frame(3)  # frames 0-2 never asked for
    assert sorted(ds._ahead) == [4, 5]
    f.left  # noqa: B018
    f4 = ds.frame(4)
    with pytest.raises(DataError, match="unreadable image"):
        f4.left  # noqa: B018
    with pytest.raises(DataError, match="unreadable image"):
        EurocDataset.open(root).frame(4).left  # noqa: B018  # the same error without it


@pytest.mark.skipif(not hasattr(os, "fork"), reason="no fork")
def test_a_fork_waits_for_the_image_being_decoded(root: Path) -> None:
    """The guard is held while an image decodes, and a fork takes it first."""
    assert euroc._DECODE_FORK_GUARD.acquire(blocking=False)  # no image is decoding now
    euroc._DECODE_FORK_GUARD.release()
    pid = os.fork()
    if pid == 0:  # the child: the guard is free again, a decode works
        ok = euroc._DECODE_FORK_GUARD.acquire(blocking=False)
        os._exit(0 if ok else 1)
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0
    assert euroc._DECODE_FORK_GUARD.acquire(blocking=False)  # and in the parent
    euroc._DECODE_FORK_GUARD.release()
