import numpy as np

from chimera.core.geometry import invert_pose, make_pose, so3_exp
from chimera.pgo.config import OnlinePgoConfig
from chimera.pgo.online import OnlinePoseGraph


def _circle(n: int, radius: float = 5.0) -> np.ndarray:
    """Two laps of a circle with the body yawing along it: every place is revisited."""
    a = np.linspace(0.0, 4 * np.pi, n, endpoint=False)
    R = so3_exp(np.column_stack([np.zeros(n), np.zeros(n), a + np.pi / 2]))
    return make_pose(R, np.column_stack([radius * np.cos(a), radius * np.sin(a), np.zeros(n)]))


def _drifting_odometry(gt: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """VIO-like estimate: relative motions with a small yaw bias and noise."""
    out = [gt[0]]
    for k in range(1, len(gt)):
        rel = invert_pose(gt[k - 1]) @ gt[k]
        noise = make_pose(
            so3_exp(np.array([0, 0, 0.002]) + rng.normal(0, 0.001, 3)), rng.normal(0, 0.005, 3)
        )
        out.append(out[-1] @ rel @ noise)
    return np.array(out)


N = 120  # keyframes on the circle
LOOP_COV = np.diag([1e-4] * 3 + [1e-3] * 3)
# a mutually consistent cluster of wrong loops: all claim a 2 m offset
WRONG = make_pose(np.eye(3), np.array([2.0, 0.0, 0.0]))


def _drifting_circle(seed: int) -> tuple[np.ndarray, np.ndarray, OnlinePoseGraph]:
    """Ground truth, drifting odometry and an empty graph told how much it drifts: this
    odometry drifts 0.17 degrees and 9 mm per keyframe, far more than the VIO the defaults
    assume."""
    gt = _circle(N)
    vio = _drifting_odometry(gt, np.random.default_rng(seed))
    config = OnlinePgoConfig(min_loop_spacing=0, odometry_sigma_t=0.02, odometry_sigma_r=0.005)
    return gt, vio, OnlinePoseGraph(config)


def test_true_loops_fix_drift_and_false_cluster_is_rejected() -> None:
    gt, vio, pg = _drifting_circle(seed=0)
    for k in range(N):
        pg.add_keyframe(k, 0.2 * k, vio[k])
    true_loops = [(k - 60, k) for k in range(62, N, 3)]
    for i, j in true_loops:
        pg.add_loop_closure(i, j, invert_pose(gt[i]) @ gt[j], LOOP_COV)
    false_loops = [(k - 40, k) for k in range(80, 92, 2)]
    for i, j in false_loops:
        pg.add_loop_closure(i, j, invert_pose(gt[i]) @ gt[j] @ WRONG, LOOP_COV)
    pg.optimize()
    assert set(pg.accepted) == set(true_loops)
    assert set(pg.rejected) == set(false_loops)
    est = pg.trajectory().poses
    err_vio = np.linalg.norm(vio[:, :3, 3] - gt[:, :3, 3], axis=1).max()
    err_pgo = np.linalg.norm(est[:, :3, 3] - gt[:, :3, 3], axis=1).max()
    assert err_vio > 0.5
    assert err_pgo < 0.2 * err_vio


def test_new_keyframes_follow_the_last_correction() -> None:
    gt = _circle(40)
    pg = OnlinePoseGraph()
    shift = make_pose(np.eye(3), np.array([0.3, 0.0, 0.0]))
    for k in range(30):
        pg.add_keyframe(k, float(k), gt[k] @ (shift if k >= 20 else np.eye(4)))
    pg.add_loop_closure(5, 25, invert_pose(gt[5]) @ gt[25], np.eye(6) * 1e-6)
    pg.optimize()
    pg.add_keyframe(30, 30.0, gt[30] @ shift)
    T = pg.trajectory().poses[30]
    np.testing.assert_allclose(T, pg.map_from_odometry() @ gt[30] @ shift, atol=1e-12)
    g = pg.graph()
    assert g.num_poses == 31 and g.num_edges == 31


def test_loops_closer_than_the_spacing_are_skipped() -> None:
    gt = _circle(60)
    pg = OnlinePoseGraph(OnlinePgoConfig(min_loop_spacing=5))
    for k in range(60):
        pg.add_keyframe(k, float(k), gt[k])
    kept = [
        pg.add_loop_closure(k - 30, k, invert_pose(gt[k - 30]) @ gt[k], np.eye(6) * 1e-4)
        for k in range(35, 60)
    ]
    assert sum(kept) == 5 and pg.num_loops == 5 and pg.redundant_loops == 20
    assert kept[0] and kept[5] and not any(kept[1:5])


def test_exact_odometry_keeps_a_single_consistent_cluster_of_true_loops() -> None:
    gt = _circle(80)
    pg = OnlinePoseGraph(OnlinePgoConfig(min_loop_spacing=0))
    for k in range(80):
        pg.add_keyframe(k, float(k), gt[k])
    loops = [(k - 40, k) for k in range(50, 60, 2)]
    for i, j in loops:
        pg.add_loop_closure(i, j, invert_pose(gt[i]) @ gt[j], np.eye(6) * 1e-4)
    pg.optimize()
    assert set(pg.accepted) == set(loops) and not pg.rejected


def test_pcm_is_fed_incrementally_and_decides_as_a_fresh_one() -> None:
    """Optimizing after every few loops tests each loop pair once over the run (not again at
    every optimization) and accepts what one PCM over the final graph accepts."""
    from chimera.pgo.robust import robust_pgo

    gt, vio, pg = _drifting_circle(seed=1)
    loops = {k: (k - 60, False) for k in range(62, N, 3)}
    loops.update({k: (k - 40, True) for k in range(80, 92, 2)})
    optimizations = 0
    for k in range(N):
        pg.add_keyframe(k, 0.2 * k, vio[k])
        if k in loops:
            i, bad = loops[k]
            Z = invert_pose(gt[i]) @ gt[k] @ (WRONG if bad else np.eye(4))
            pg.add_loop_closure(i, k, Z, LOOP_COV)
            if pg.num_loops % 4 == 0:
                pg.optimize()
                optimizations += 1
    pg.optimize()
    L = pg.num_loops
    assert optimizations >= 5
    assert pg.pcm_pair_tests == L * (L - 1) // 2
    fresh = robust_pgo(pg.graph(), pg.config.robust, pg.config.solver)
    graph = pg.graph()
    assert sorted(map(tuple, fresh.pairs(graph, fresh.accepted))) == sorted(pg.accepted)
    assert set(pg.rejected) == {(k - 40, k) for k in range(80, 92, 2)}
