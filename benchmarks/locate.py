"""Object localization benchmark: chimera.gnc (FPFH + max clique + GNC-TLS) next to Open3D's
RANSAC, in one run, on the *same* points, normals and FPFH features (ours; Open3D's own
``compute_fpfh_feature`` equals them to 1e-9, see tests/test_locate.py).

(a) the Stanford bunny placed in clutter (random boxes, a floor), Gaussian noise, half of it cut
    away (partial overlap):
    - solver track: identical correspondence sets with 50-99 % outliers (1000 correspondences:
      true model-scene pairs plus FPFH's wrong matches and random pairs) fed to
      ``estimate_pose`` and to ``registration_ransac_based_on_correspondence``;
    - pipeline track: each library's own matching on the same features (ours: ``locate``, mutual
      NN; Open3D: ``registration_ransac_based_on_feature_matching``, mutual filter, tutorial
      checkers 0.9 / 1.5 v, 100 000 iterations);
(b) the 3DMatch fragment pair (no ground-truth transform): fitness, inlier RMSE and agreement;
(c) synthetic semantic maps: several copies of an asymmetric object among clutter; instance
    recall at <= 5 cm / 3 deg, ours vs sequential Open3D RANSAC with the same verification and
    removal.

Success: rotation error <= 5 deg and translation error <= 5 cm. Thresholds: beta = v (ours) and
max_correspondence_distance = 1.5 v (Open3D's reference setting). Times are wall-clock on a
shared 2-core machine.

    .venv/bin/python benchmarks/locate.py [--seeds 3] [--first-seed 100]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from chimera.core.geometry import rotation_angle
from chimera.gnc.correspondences import match_features
from chimera.gnc.features import estimate_normals
from chimera.gnc.locate import DescribedCloud, describe, estimate_pose, locate
from chimera.io.ply import read_ply

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from locate_scenes import cluttered_scene, compound_object, random_poses

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "registration"


def err(R_est, t_est, R, t) -> tuple[float, float]:
    return float(np.degrees(rotation_angle(R_est.T @ R))), float(np.linalg.norm(t_est - t))


def ok(e: tuple[float, float], deg: float = 5.0, m: float = 0.05) -> bool:
    return e[0] <= deg and e[1] <= m


def o3d_cloud(o3d, c: DescribedCloud):
    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(c.points)
    pc.normals = o3d.utility.Vector3dVector(c.normals)
    f = o3d.pipelines.registration.Feature()
    f.data = np.ascontiguousarray(c.features.T)
    return pc, f


def o3d_ransac_corr(o3d, src, dst, corr, thr):
    reg = o3d.pipelines.registration
    tic = time.perf_counter()
    res = reg.registration_ransac_based_on_correspondence(
        src,
        dst,
        o3d.utility.Vector2iVector(corr),
        thr,
        reg.TransformationEstimationPointToPoint(False),
        3,
        [
            reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
            reg.CorrespondenceCheckerBasedOnDistance(thr),
        ],
        reg.RANSACConvergenceCriteria(100000, 0.999),
    )
    T = np.asarray(res.transformation)
    return T[:3, :3], T[:3, 3], time.perf_counter() - tic, res


def o3d_ransac_feat(o3d, src, dst, fs, fd, thr):
    reg = o3d.pipelines.registration
    tic = time.perf_counter()
    res = reg.registration_ransac_based_on_feature_matching(
        src,
        dst,
        fs,
        fd,
        True,
        thr,
        reg.TransformationEstimationPointToPoint(False),
        3,
        [
            reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
            reg.CorrespondenceCheckerBasedOnDistance(thr),
        ],
        reg.RANSACConvergenceCriteria(100000, 0.999),
    )
    T = np.asarray(res.transformation)
    return T[:3, :3], T[:3, 3], time.perf_counter() - tic, res


def bunny_scene(bunny, rng, v):
    """Bunny at a random pose, half cut away, in clutter with 1 mm noise; returns clouds + GT."""
    R = Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix()
    t = np.array([*rng.uniform(-0.4, 0.4, 2), 0.1])
    normals, _ = estimate_normals(bunny, 0.01, outward=True)
    d = rng.normal(size=3)
    keep = bunny @ (d / np.linalg.norm(d)) < 0.02  # a random plane cuts part of it away
    placed, pn = bunny[keep] @ R.T + t, normals[keep] @ R.T
    clutter, cn = cluttered_scene(np.zeros((0, 3)), np.zeros((0, 3)), [], 0.005, 0.0, rng, 10)
    sp = np.concatenate([placed, clutter])
    sp += rng.normal(0, 0.001, sp.shape)
    scene = describe(sp, v, normals=np.concatenate([pn, cn]))
    return scene, R, t, keep.mean()


def track_a(o3d, seeds: list[int]) -> None:
    path = DATA / "bunny" / "bun_zipper_res3.ply"
    if not path.exists():
        print("(a) bunny not available: skipped")
        return
    bunny = read_ply(path).vertices
    bunny = bunny - bunny.mean(axis=0)
    v = 0.005
    model = describe(bunny, v, outward=True)
    ratios = (0.5, 0.8, 0.9, 0.95, 0.98, 0.99)
    stats = {r: {"ours": [], "o3d": []} for r in ratios}
    pipe: dict[str, list] = {"ours": [], "o3d": []}
    certified: dict[float, list[bool]] = {r: [] for r in ratios}
    for seed in seeds:
        rng = np.random.default_rng(seed)
        scene, R, t, overlap = bunny_scene(bunny, rng, v)
        placed = model.points @ R.T + t
        d, nn = cKDTree(scene.points).query(placed, k=1)
        true = np.flatnonzero(d <= v)  # model points whose true partner is in the scene
        fpfh_pairs = match_features(model.features, scene.features, max_correspondences=5000)
        wrong = fpfh_pairs[
            np.linalg.norm(placed[fpfh_pairs[:, 0]] - scene.points[fpfh_pairs[:, 1]], axis=1)
            > 2 * v
        ]
        for r in ratios:
            n_in = max(3, round((1 - r) * 1000))
            inl = rng.choice(true, min(n_in, len(true)), replace=False)
            pairs_in = np.column_stack([inl, nn[inl]])
            n_out = 1000 - len(pairs_in)
            rnd = np.column_stack(
                [rng.integers(0, len(model), n_out), rng.integers(0, len(scene), n_out)]
            )
            pairs_out = np.concatenate([wrong, rnd])[:n_out]
            corr = np.concatenate([pairs_in, pairs_out])
            tic = time.perf_counter()
            est = estimate_pose(model.points[corr[:, 0]], scene.points[corr[:, 1]], v, min_clique=3)
            stats[r]["ours"].append(
                (
                    ok(err(est.rotation, est.translation, R, t)) and est.valid,
                    time.perf_counter() - tic,
                )
            )
            if est.valid:  # the certificate, timed apart (opt-in in the CLI)
                cert = estimate_pose(
                    model.points[corr[:, 0]],
                    scene.points[corr[:, 1]],
                    v,
                    min_clique=3,
                    certify=True,
                )
                certified[r].append(cert.certified)
            if o3d is not None:
                (ms, _), (ss, _) = o3d_cloud(o3d, model), o3d_cloud(o3d, scene)
                Ro, to, dt, _ = o3d_ransac_corr(o3d, ms, ss, corr, 1.5 * v)
                stats[r]["o3d"].append((ok(err(Ro, to, R, t)), dt))
        tic = time.perf_counter()
        found = locate(model, scene, v, v, max_instances=1)
        e = err(found[0].rotation, found[0].translation, R, t) if found else (180.0, 1.0)
        pipe["ours"].append((ok(e), time.perf_counter() - tic))
        if o3d is not None:
            (ms, mf), (ss, sf) = o3d_cloud(o3d, model), o3d_cloud(o3d, scene)
            Ro, to, dt, _ = o3d_ransac_feat(o3d, ms, ss, mf, sf, 1.5 * v)
            pipe["o3d"].append((ok(err(Ro, to, R, t)), dt))
        print(
            f"  seed {seed}: overlap {overlap:.2f}, {len(scene)} scene / {len(model)} model pts, "
            f"{len(true)} true pairs, FPFH mutual inlier ratio "
            f"{1 - len(wrong) / max(len(fpfh_pairs), 1):.3f}"
        )

    def cell(rows):
        if not rows:
            return f"{'-':>8} {'-':>8}"
        s = np.mean([r[0] for r in rows])
        return f"{s:>8.2f} {np.median([r[1] for r in rows]):>7.3f}s"

    print("(a) bunny in clutter, solver track (same 1000 correspondences): success / median time")
    print(f"  {'outliers':>8} | {'chimera':>17} | {'open3d RANSAC':>17} | chimera certified")
    for r in ratios:
        c = certified[r]
        print(
            f"  {r:>8.2f} | {cell(stats[r]['ours'])} | {cell(stats[r]['o3d'])} | {sum(c)}/{len(c)}"
        )
    print(
        f"  pipeline track (own matching): chimera {cell(pipe['ours'])} | "
        f"open3d {cell(pipe['o3d'])}"
    )


def track_b(o3d) -> None:
    root = DATA / "3dmatch_pair_teaser_fpfh"
    if not root.exists():
        print("(b) 3DMatch pair not available: skipped")
        return
    v = 0.05
    src = describe(read_ply(root / "cloud_bin_0.ply").vertices, v, viewpoint=np.zeros(3))
    dst = describe(read_ply(root / "cloud_bin_4.ply").vertices, v, viewpoint=np.zeros(3))
    pairs = match_features(src.features, dst.features, max_correspondences=5000)
    tree = cKDTree(dst.points)

    def quality(R, t):
        d, _ = tree.query(src.points @ R.T + t, k=1)
        inl = d <= 1.5 * v
        corr_res = np.linalg.norm(
            src.points[pairs[:, 0]] @ R.T + t - dst.points[pairs[:, 1]], axis=1
        )
        return (
            inl.mean(),
            float(np.sqrt(np.mean(d[inl] ** 2))) if inl.any() else np.nan,
            (corr_res <= v).mean(),
        )

    print(
        f"(b) 3DMatch cloud_bin_0 -> cloud_bin_4 at v = {v}: {len(src)} / {len(dst)} points, "
        f"{len(pairs)} mutual FPFH matches"
    )
    print(f"  {'method':<16} {'fitness':>8} {'RMSE':>8} {'corr. inlier ratio':>19} {'time':>8}")
    for beta in (0.5 * v, v, 1.5 * v):
        tic = time.perf_counter()
        est = estimate_pose(src.points[pairs[:, 0]], dst.points[pairs[:, 1]], beta, min_clique=3)
        dt = time.perf_counter() - tic
        f, rmse, ir = quality(est.rotation, est.translation)
        print(f"  chimera b={beta / v:.1f}v  {f:>8.3f} {rmse:>8.4f} {ir:>19.3f} {dt:>7.2f}s")
        R0, t0 = est.rotation, est.translation
    if o3d is not None:
        (ps, fs), (pd, fd) = o3d_cloud(o3d, src), o3d_cloud(o3d, dst)
        for k in range(3):
            Ro, to, dt, _ = o3d_ransac_feat(o3d, ps, pd, fs, fd, 1.5 * v)
            f, rmse, ir = quality(Ro, to)
            e = err(Ro, to, R0, t0)
            print(
                f"  open3d run {k}     {f:>8.3f} {rmse:>8.4f} {ir:>19.3f} {dt:>7.2f}s  "
                f"(vs chimera 1.5v: {e[0]:.2f} deg, {100 * e[1]:.1f} cm)"
            )


def track_c(o3d, seeds: list[int], copies: int = 4) -> None:
    v = 0.01
    found_ours = found_o3d = total = 0
    t_ours: list[float] = []
    t_o3d: list[float] = []
    for seed in seeds:
        rng = np.random.default_rng(seed)
        mp, mn = compound_object(0.004, rng)
        model = describe(mp, v, normals=mn)
        poses = random_poses(copies, rng, spread=0.8)
        sp, sn = cluttered_scene(mp, mn, poses, 0.005, 0.002, rng, n_clutter=10)
        scene = describe(sp, v, normals=sn)
        total += copies
        tic = time.perf_counter()
        inst = locate(model, scene, v, v, max_instances=copies + 2)
        t_ours.append(time.perf_counter() - tic)
        found_ours += sum(
            any(ok(err(i.rotation, i.translation, R, t), 3.0) for i in inst) for R, t in poses
        )
        if o3d is not None:
            tic = time.perf_counter()
            est = o3d_sequential(o3d, model, scene, v, copies + 2)
            t_o3d.append(time.perf_counter() - tic)
            found_o3d += sum(any(ok(err(Ri, ti, R, t), 3.0) for Ri, ti in est) for R, t in poses)
    print(
        f"(c) synthetic semantic maps, {len(seeds)} scenes x {copies} instances + 10 clutter "
        f"boxes + floor: recall at <= 5 cm / 3 deg"
    )
    print(
        f"  chimera locate      recall {found_ours / total:.3f}  "
        f"median {np.median(t_ours):.2f} s/scene"
    )
    if o3d is not None:
        print(
            f"  open3d sequential   recall {found_o3d / total:.3f}  "
            f"median {np.median(t_o3d):.2f} s/scene"
        )


def o3d_sequential(o3d, model, scene, v, k_max):
    """Open3D RANSAC in the same verify-and-remove loop as ``locate``."""
    alive = np.ones(len(scene), bool)
    out = []
    failures = 0
    ms, mf = o3d_cloud(o3d, model)
    while len(out) < k_max and failures < 3 and alive.sum() > 10:
        sub = DescribedCloud(scene.points[alive], scene.normals[alive], scene.features[alive])
        ss, sf = o3d_cloud(o3d, sub)
        R, t, _, res = o3d_ransac_feat(o3d, ms, ss, mf, sf, 1.5 * v)
        if res.fitness >= 0.5:
            out.append((R, t))
            d, _ = cKDTree(model.points @ R.T + t).query(
                scene.points, k=1, distance_upper_bound=2 * v
            )
            alive &= ~np.isfinite(d)
            failures = 0
        else:
            failures += 1
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--first-seed", type=int, default=100)
    args = ap.parse_args()
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    try:
        import open3d as o3d
    except ImportError:
        o3d = None
        print("(open3d not importable: baseline columns skipped; pip install open3d-cpu==0.19.0)")
    print(f"seeds {seeds}; times on a shared machine (under load), 2 cores")
    track_a(o3d, seeds)
    track_b(o3d)
    track_c(o3d, seeds)


if __name__ == "__main__":
    main()
