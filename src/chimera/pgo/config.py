"""Configuration of the robust and online pose-graph optimization (importable without GTSAM)."""

from __future__ import annotations

import math
from typing import Literal

from pydantic import Field

from chimera.config import Section


def chi2_quantile(prob: float, dof: int) -> float:
    """The chi-square quantile ``scipy.stats.chi2.ppf(prob, dof)``, computed as scipy.stats does
    (2 P^-1(dof / 2, prob)) from scipy.special: importing scipy.stats costs about 0.6 s of CPU,
    which a run would pay at its first loop closure."""
    from scipy.special import gammaincinv

    return float(2.0 * gammaincinv(dof / 2.0, prob))


class PcmConfig(Section):
    """PCM thresholds. A raw ``*_threshold`` (Mahalanobis distance) overrides the probability;
    a negative threshold disables that test, as in Kimera-RPGO.

    The probabilities are high on purpose: a clique needs *every* pair of true loops to pass, and
    at probability p about (1 - p) n^2 / 2 of the n true loops' pairs fail by chance.
    """

    odom_probability: float = Field(0.999999, gt=0.0, lt=1.0)
    loop_probability: float = Field(0.999999, gt=0.0, lt=1.0)
    odom_threshold: float | None = None
    loop_threshold: float | None = None
    clique_method: str = Field("exact", pattern="^(exact|heuristic)$")
    clique_time_limit: float = Field(10.0, gt=0.0)

    def squared_thresholds(self, dim: int) -> tuple[float, float]:
        """(odometry, loop) thresholds on the squared Mahalanobis distance; inf disables."""
        dof = 3 if dim == 2 else 6

        def one(raw: float | None, prob: float) -> float:
            if raw is None:
                return chi2_quantile(prob, dof)
            return math.inf if raw < 0 else float(raw) ** 2

        return one(self.odom_threshold, self.odom_probability), one(
            self.loop_threshold, self.loop_probability
        )


class GncPgoConfig(Section):
    """GTSAM GNC settings; the inlier threshold is 0.5 chi2^-1(probability, dof) on each factor's
    error (GTSAM's ``setInlierCostThresholdsAtProbability``)."""

    inlier_probability: float = Field(0.999, gt=0.0, lt=1.0)
    loss: str = Field("tls", pattern="^(tls|gm)$")
    relative_cost_tol: float = Field(1e-5, gt=0.0)
    weights_tol: float = Field(1e-4, gt=0.0)


class RobustPgoConfig(Section):
    pcm: PcmConfig = Field(default_factory=PcmConfig)
    gnc: GncPgoConfig = Field(default_factory=GncPgoConfig)
    prior_sigma: float = Field(1e-4, gt=0.0)  # gauge prior on the first vertex (m and rad)
    # pcm+gnc: re-test clusters of accepted loops against the TLS cost (see prune_clusters)
    cluster_check: bool = True
    cluster_window: int = Field(30, ge=1)


class OnlinePgoConfig(Section):
    """The pose graph built during a run: edge uncertainties, robust solver, loop spacing."""

    robust: Literal["none", "pcm", "gnc", "pcm+gnc"] = "pcm+gnc"
    # per keyframe edge: set them to the odometry's drift. Our VIO drifts ~1 mm and well under
    # 0.1 degree between keyframes; looser odometry lets the loops' few-cm errors into the
    # trajectory (40 s room: PGO ATE 1.07 cm with 2 cm / 0.005 rad, 0.56 cm with these, VIO
    # 0.76 cm), tighter makes PCM reject true loops after a drift the sigmas do not allow
    odometry_sigma_t: float = Field(0.005, gt=0.0)  # metres
    odometry_sigma_r: float = Field(0.002, gt=0.0)  # radians
    loop_min_sigma_t: float = Field(0.02, gt=0.0)  # floor on a loop's reported uncertainty
    loop_min_sigma_r: float = Field(0.005, gt=0.0)
    min_loop_spacing: int = Field(
        5, ge=0, description="Keyframes between the queries of two loops kept in the graph: "
        "consecutive queries revisiting one place add little, and PCM's cost grows with the "
        "square of the number of loops.",
    )  # fmt: skip
    solver: RobustPgoConfig = Field(default_factory=RobustPgoConfig)
