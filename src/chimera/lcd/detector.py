"""Keyframe loop-closure detection: bag-of-words retrieval, then geometric verification.

Per keyframe: ORB on the rectified left image, a TF-IDF bag of words queried against keyframes
older than an exclusion window; a keyframe that is stored has each keypoint stereo-matched once
(so a later match needs no images), one that is not (a revisit) only its verification's
inliers. Candidates pass, in order: a score normalized by the similarity to the previous
keyframe (how alike two views of one place look *here*), island grouping of neighbouring hits
(the best island's best entry, not the global best hit as Kimera takes), temporal consistency
over several consecutive queries, 5-point essential RANSAC, stereo 3D-3D RANSAC whose rotation
must agree with the 5-point one, and a bound on the uncertainty of the loop's translation (few,
distant inliers locate a loop poorly). Precision is what matters: each test can only reject.

Each keyframe's work is bounded whatever the scene: at most ``orb_features`` keypoints, the
``max_candidates`` best database entries, and one geometric verification (the best island's
best entry, once it is temporally consistent); the 5-point RANSAC stops once its confidence is
reached, the stereo one scores a fixed batch of hypotheses. ``LcdStats`` counts that work.

A keyframe that closes a verified loop to a view taken from about the same pose is not stored:
its place is in the database already, so the database grows with the space explored rather than
with the time spent in it (a robot circling a room for an hour keeps about its first lap).
"""

from __future__ import annotations

import bisect
import heapq
import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from chimera.core.geometry import adjoint, invert_pose, make_pose, rotation_angle, skew
from chimera.core.pose_graph import swap_tangent
from chimera.lcd.config import LoopClosureConfig
from chimera.lcd.vocabulary import BowDatabase, Vocabulary, bow_score, default_vocabulary
from chimera.vio.camera import StereoRig
from chimera.vio.ransac import mono_ransac_5point, stereo_covariances, stereo_ransac_arun
from chimera.vio.stereo_matching import StereoStatus, match_stereo


@dataclass
class LoopClosure:
    """A verified loop: ``T_match_query`` maps query-body coordinates into the match body."""

    query_id: int
    match_id: int
    query_stamp: float
    match_stamp: float
    T_match_query: np.ndarray  # (4, 4) body frame
    covariance: np.ndarray  # (6, 6), tangent order (rotation, translation), body frame
    score: float
    mono_inliers: int
    stereo_inliers: int


@dataclass
class _KeyframeEntry:
    kf_id: int
    stamp: float
    keypoints: np.ndarray  # (n, 2) rectified px
    descriptors: np.ndarray  # (n, 32) uint8
    uR: np.ndarray  # (n,) right column, NaN where no valid stereo match (or not matched yet)
    # the rectified pair while some keypoints are not stereo-matched yet (None: uR is final),
    # and which are: a query that is not stored matches only its verification's inliers
    images: tuple[np.ndarray, np.ndarray] | None = None
    matched: np.ndarray | None = None  # (n,) bool


@dataclass
class LcdStats:
    queries: int = 0
    candidates: int = 0
    consistent: int = 0
    verified: int = 0
    rejected_mono: int = 0
    rejected_stereo: int = 0
    rejected_uncertain: int = 0
    places: int = 0  # keyframes stored in the database
    # work counted (the budgets): keypoints described, candidates grouped per query, and
    # geometric verifications run (one per consistent query)
    features: int = 0
    features_max: int = 0
    stereo_matched: int = 0  # keypoints stereo-matched (stored places: all; others: inliers)
    candidates_max: int = 0
    verifications: int = 0
    timing_ms: list[float] = field(default_factory=list)


class LoopClosureDetector:
    """Feed keyframes in time order with :meth:`add_keyframe`; it returns verified loops."""

    def __init__(
        self,
        rig: StereoRig,
        vocabulary: Vocabulary | None = None,
        config: LoopClosureConfig | None = None,
    ):
        """``vocabulary`` defaults to the shipped one; ignored when the config asks for a
        vocabulary built incrementally from the keyframes themselves."""
        self.rig = rig
        self.config = config or LoopClosureConfig()
        c = self.config
        self.vocabulary: Vocabulary | None = None
        if c.vocabulary == "shipped":
            self.vocabulary = vocabulary if vocabulary is not None else default_vocabulary()
        self._orb = cv2.ORB.create(nfeatures=c.orb_features, fastThreshold=c.orb_fast_threshold)
        self._matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
        self._db = BowDatabase(None if self.vocabulary is None else self.vocabulary.num_words)
        self._entries: list[_KeyframeEntry] = []
        self._stamps: list[float] = []  # of the entries, increasing
        self._prev_bow: dict[int, float] | None = None
        self._queries = 0  # keyframes seen, stored or not
        self._last_island: tuple[int, int] | None = None
        self._last_query: int | None = None
        self._consistent = 0
        self.stats = LcdStats()

    def add_keyframe(
        self, kf_id: int, stamp: float, left_rect: np.ndarray, right_rect: np.ndarray | None
    ) -> LoopClosure | None:
        """Describe, query and store one keyframe; a verified loop to an older one, or None."""
        t0 = time.perf_counter()
        entry = self._describe(kf_id, stamp, left_rect, right_rect)
        c = self.config
        bow = {} if self.vocabulary is None else self.vocabulary.transform(entry.descriptors)
        loop = self._detect(entry, bow)
        self._queries += 1
        self._prev_bow = bow
        if not (c.skip_revisited and loop is not None and self._duplicates(loop)):
            self._stereo(entry, None)
            self._db.add(bow)
            self._entries.append(entry)
            self._stamps.append(entry.stamp)
            self.stats.places = n = len(self._entries)
            if c.vocabulary == "incremental" and n % c.incremental_rebuild_every == 0:
                self._rebuild_vocabulary()
        self.stats.timing_ms.append((time.perf_counter() - t0) * 1e3)
        return loop

    def _duplicates(self, loop: LoopClosure) -> bool:
        """The query sees the place from about where the matched keyframe did."""
        T = loop.T_match_query
        c = self.config
        return bool(
            np.linalg.norm(T[:3, 3]) <= c.revisit_max_distance_m
            and np.degrees(rotation_angle(T[:3, :3])) <= c.revisit_max_angle_deg
        )

    def _rebuild_vocabulary(self) -> None:
        """Retrain on every stored keyframe and re-index them (incremental vocabulary mode;
        called right after storing the latest keyframe, the next query's previous one)."""
        step = max(1, len(self._entries) // 200)
        sample = [e.descriptors for e in self._entries[::step]]
        self.vocabulary = Vocabulary.train(sample, branching=10, depth=3, iters=4)
        self._db = BowDatabase(self.vocabulary.num_words)
        for e in self._entries:
            self._db.add(self.vocabulary.transform(e.descriptors))
        self._prev_bow = self.vocabulary.transform(self._entries[-1].descriptors)

    def _describe(
        self, kf_id: int, stamp: float, left: np.ndarray, right: np.ndarray | None
    ) -> _KeyframeEntry:
        """ORB keypoints and descriptors; the stereo match of each keypoint is left to
        :meth:`_stereo` (only a stored keyframe needs every one)."""
        kps, desc = self._orb.detectAndCompute(left, None)
        self.stats.features += len(kps)
        self.stats.features_max = max(self.stats.features_max, len(kps))
        if desc is None or not kps:
            return _KeyframeEntry(
                kf_id, stamp, np.zeros((0, 2)), np.zeros((0, 32), np.uint8), np.zeros(0)
            )
        # float32 storage (ORB's own): sub-millipixel precision at half the memory of a
        # growing database; one C call instead of a Python loop over the keypoints
        pts = np.asarray(cv2.KeyPoint.convert(kps), dtype=np.float32).reshape(-1, 2)
        entry = _KeyframeEntry(kf_id, stamp, pts, desc, np.full(len(pts), np.nan, np.float32))
        if right is not None:
            entry.images = (left, right)
            entry.matched = np.zeros(len(pts), bool)
        return entry

    def _stereo(self, entry: _KeyframeEntry, index: np.ndarray | None) -> None:
        """Stereo-match the keypoints ``index`` (None: all) not matched yet; once all are, the
        images are let go. Each keypoint is matched on its own, so the result does not depend
        on which are matched when."""
        if entry.images is None or entry.matched is None:
            return
        todo = ~entry.matched if index is None else np.zeros(len(entry.matched), bool)
        if index is not None:
            todo[index] = True
            todo &= ~entry.matched
        sel = np.flatnonzero(todo)
        if len(sel):
            c = self.config
            fb = self.rig.fx_baseline
            left, right = entry.images
            pts = np.asarray(entry.keypoints[sel], dtype=np.float64)
            # the keypoints as ORB found them (float32 loses nothing ORB resolves)
            uR, _, status = match_stereo(
                left,
                right,
                pts,
                min_disparity=fb / c.max_depth_m,
                max_disparity=fb / c.stereo_min_depth_m,
            )
            entry.uR[sel] = np.where(status == StereoStatus.VALID, uR, np.nan)
            entry.matched[sel] = True
            self.stats.stereo_matched += len(sel)
        if entry.matched.all():
            entry.images, entry.matched = None, None

    def _detect(self, entry: _KeyframeEntry, bow: dict[int, float]) -> LoopClosure | None:
        c = self.config
        n_old = bisect.bisect_left(self._stamps, entry.stamp - c.exclude_recent_s)
        if n_old == 0 or not bow or self._prev_bow is None:
            return None
        self.stats.queries += 1
        nss = bow_score(bow, self._prev_bow)
        if nss < c.min_nss:
            return None
        scores = self._db.query(bow, max_entry=n_old - 1)
        hits = [(i, s / nss) for i, s in scores.items() if s / nss >= c.min_normalized_score]
        if len(hits) > c.max_candidates:
            hits = heapq.nlargest(c.max_candidates, hits, key=lambda h: (h[1], -h[0]))
        hits.sort()
        self.stats.candidates_max = max(self.stats.candidates_max, len(hits))
        if not hits:
            self._consistent = 0
            return None
        island = self._best_island(hits)
        best_entry, best_score = max(
            ((i, s) for i, s in hits if island[0] <= i <= island[1]), key=lambda h: h[1]
        )
        self.stats.candidates += 1
        self._update_consistency(self._queries, island)
        if self._consistent < c.temporal_consistency:
            return None
        self.stats.consistent += 1
        self.stats.verifications += 1
        loop = self._verify(entry, self._entries[best_entry], best_score)
        if loop is not None:
            self.stats.verified += 1
        return loop

    def _best_island(self, hits: list[tuple[int, float]]) -> tuple[int, int]:
        """Group hits whose entry ids are at most ``max_island_gap`` apart; best summed score."""
        islands: list[tuple[int, int, float]] = []
        start, end, total = hits[0][0], hits[0][0], hits[0][1]
        for i, s in hits[1:]:
            if i - end <= self.config.max_island_gap:
                end, total = i, total + s
            else:
                islands.append((start, end, total))
                start, end, total = i, i, s
        islands.append((start, end, total))
        a, b, _ = max(islands, key=lambda isl: isl[2])
        return a, b

    def _update_consistency(self, query: int, island: tuple[int, int]) -> None:
        c = self.config
        prev, prev_q = self._last_island, self._last_query
        near = (
            prev is not None
            and prev_q is not None
            and query - prev_q <= c.max_query_gap
            and island[0] <= prev[1] + c.max_island_gap
            and prev[0] <= island[1] + c.max_island_gap
        )
        self._consistent = self._consistent + 1 if near else 1
        self._last_island, self._last_query = island, query

    def _verify(
        self, query: _KeyframeEntry, match: _KeyframeEntry, score: float
    ) -> LoopClosure | None:
        c = self.config
        if len(query.descriptors) < 2 or len(match.descriptors) < 2:
            return None
        knn = self._matcher.knnMatch(query.descriptors, match.descriptors, k=2)
        pairs = np.array(
            [
                (m[0].queryIdx, m[0].trainIdx)
                for m in knn
                if len(m) == 2 and m[0].distance < c.lowe_ratio * m[1].distance
            ],
            dtype=np.int64,
        ).reshape(-1, 2)
        if len(pairs) < c.min_mono_inliers:
            self.stats.rejected_mono += 1
            return None
        qi, mi = pairs[:, 0], pairs[:, 1]
        x_match = self.rig.bearings(match.keypoints[mi])
        x_query = self.rig.bearings(query.keypoints[qi])
        mono = mono_ransac_5point(
            x_match, x_query, focal=self.rig.fx, threshold_px=c.mono_threshold_px
        )
        if mono.R is None or mono.inliers.sum() < c.min_mono_inliers:
            self.stats.rejected_mono += 1
            return None
        self._stereo(query, qi[mono.inliers])
        self._stereo(match, mi[mono.inliers])
        keep = mono.inliers & np.isfinite(query.uR[qi]) & np.isfinite(match.uR[mi])
        if keep.sum() < c.min_stereo_inliers:
            self.stats.rejected_stereo += 1
            return None
        qk, mk = qi[keep], mi[keep]
        s_query = np.column_stack([query.keypoints[qk, 0], query.uR[qk], query.keypoints[qk, 1]])
        s_match = np.column_stack([match.keypoints[mk, 0], match.uR[mk], match.keypoints[mk, 1]])
        p_query = self.rig.backproject(s_query[:, 0], s_query[:, 1], s_query[:, 2])
        p_match = self.rig.backproject(s_match[:, 0], s_match[:, 1], s_match[:, 2])
        cov_q = stereo_covariances(self.rig.backproject_jacobian(s_query), c.pixel_sigma)
        cov_m = stereo_covariances(self.rig.backproject_jacobian(s_match), c.pixel_sigma)
        stereo = stereo_ransac_arun(p_match, p_query, cov_m, cov_q, threshold=c.stereo_threshold)
        if stereo.R is None or stereo.inliers.sum() < c.min_stereo_inliers:
            self.stats.rejected_stereo += 1
            return None
        disagreement = np.degrees(rotation_angle(mono.R.T @ stereo.R))
        if disagreement > c.max_rotation_disagreement_deg:
            self.stats.rejected_stereo += 1
            return None
        inl = stereo.inliers
        assert stereo.t is not None  # a rotation comes with its translation
        info_cam = _pose_information(stereo.R, p_query[inl], cov_m[inl], cov_q[inl])
        T_cam = make_pose(stereo.R, stereo.t)
        T_B_C = self.rig.T_B_Lrect
        T_body = T_B_C @ T_cam @ invert_pose(T_B_C)
        Ad = swap_tangent(adjoint(T_B_C))  # (rotation, translation) order
        try:
            cov_cam = np.linalg.inv(info_cam)
        except np.linalg.LinAlgError:
            return None
        cov = Ad @ cov_cam @ Ad.T
        if np.sqrt(max(np.linalg.eigvalsh(cov[3:, 3:]).max(), 0.0)) > c.max_translation_sigma_m:
            self.stats.rejected_uncertain += 1
            return None
        return LoopClosure(
            query_id=query.kf_id,
            match_id=match.kf_id,
            query_stamp=query.stamp,
            match_stamp=match.stamp,
            T_match_query=T_body,
            covariance=cov,
            score=score,
            mono_inliers=int(mono.inliers.sum()),
            stereo_inliers=int(inl.sum()),
        )


def _pose_information(
    R: np.ndarray, p_cur: np.ndarray, cov_ref: np.ndarray, cov_cur: np.ndarray
) -> np.ndarray:
    """Gauss-Newton information of (rotation, translation) from 3D-3D residuals.

    Residual r = p_ref - (R p_cur + t) with the pose perturbed on the right,
    T = T_hat Exp(xi): dr/dtheta = R [p_cur]x, dr/dt = -R.
    """
    S = cov_ref + R @ cov_cur @ R.T
    W = np.linalg.inv(S)
    J = np.zeros((len(p_cur), 3, 6))
    J[:, :, :3] = R @ skew(p_cur)
    J[:, :, 3:] = -R
    return np.einsum("nki,nkl,nlj->ij", J, W, J)
