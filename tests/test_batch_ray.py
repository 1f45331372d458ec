"""``chimera batch`` on a local Ray (``num_cpus=2``), and on a two-node cluster (slow).

Ray binds and dials the host's outward address unless the only interface is loopback, so these
tests run only inside a loopback-only network namespace: ``make test-ray`` (or
``tests/ray_netns.sh python -m pytest tests/test_batch_ray.py``). Anywhere else they skip.
"""

from __future__ import annotations

import csv
import ipaddress
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import batch_helpers
from batch_helpers import VIO_GRID, pose_graphs, results, tiny_sequence, write_suite

ray = pytest.importorskip("ray", reason="Ray is optional: pip install 'chimera-slam[batch]'")


def _interfaces() -> list[str]:
    lines = Path("/proc/self/net/dev").read_text().splitlines()[2:]
    return [ln.split(":")[0].strip() for ln in lines]


if _interfaces() != ["lo"]:
    pytest.skip(
        os.environ.get("CHIMERA_NETNS_UNAVAILABLE")
        or "Ray tests run only in a loopback-only network namespace: make test-ray "
        "(tests/ray_netns.sh python -m pytest tests/test_batch_ray.py)",
        allow_module_level=True,
    )

from chimera.batch import run_batch  # noqa: E402
from chimera.batch.executors import RayExecutor  # noqa: E402
from chimera.cli import main  # noqa: E402
from chimera.eval import ate, load_trajectory  # noqa: E402
from chimera.io.euroc import EurocDataset  # noqa: E402


def chimera(*args: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen([sys.executable, "-m", "chimera", *args], stderr=subprocess.PIPE)


@pytest.fixture(scope="module")
def room(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tiny_sequence(tmp_path_factory.mktemp("room") / "room")


def _descendants(root: int) -> set[int]:
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        children.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    found, todo = set(), [root]
    while todo:
        for c in children.get(todo.pop(), []):
            if c not in found:
                found.add(c)
                todo.append(c)
    return found


def _address(hex_addr: str) -> ipaddress.IPv4Address | ipaddress.IPv6Address:
    raw = bytes.fromhex(hex_addr)
    if len(raw) == 4:
        return ipaddress.IPv4Address(raw[::-1])
    return ipaddress.IPv6Address(b"".join(raw[i : i + 4][::-1] for i in range(0, 16, 4)))


def _loopback(a: ipaddress.IPv4Address | ipaddress.IPv6Address) -> bool:
    mapped = getattr(a, "ipv4_mapped", None)
    return a.is_loopback or (mapped is not None and mapped.is_loopback)


def inet_sockets(pids: set[int]) -> list[tuple[int, str, str, str]]:
    """(pid, protocol, local, remote) of every TCP/UDP socket the processes hold."""
    table: dict[str, tuple[str, str, str]] = {}
    for proto in ("tcp", "tcp6", "udp", "udp6"):
        for line in Path(f"/proc/self/net/{proto}").read_text().splitlines()[1:]:
            f = line.split()
            table[f[9]] = (proto, f[1], f[2])
    out = []
    for pid in pids:
        try:
            fds = list(Path(f"/proc/{pid}/fd").iterdir())
        except OSError:
            continue
        for fd in fds:
            try:
                target = os.readlink(fd)
            except OSError:
                continue
            inode = target[8:-1] if target.startswith("socket:[") else None
            if inode in table:
                proto, local, remote = table[inode]
                out.append((pid, proto, local, remote))
    return out


def test_every_ray_socket_is_on_loopback(tmp_path):
    graphs = pose_graphs(tmp_path / "g", 1)
    suite = write_suite(tmp_path / "s.yaml", command="pgo", datasets=[str(graphs[0])])
    from chimera.batch import plan_batch

    plan = plan_batch(suite, tmp_path / "out")
    with RayExecutor(workers=2, cpus_per_job=1) as ex:
        got: list[dict] = []
        ex.run(plan.todo, str(plan.out), 0, lambda job, r: got.append(r))
        assert got[0]["status"] == "ok" and got[0]["node_id"]
        sockets = inet_sockets(_descendants(os.getpid()) | {os.getpid()})
    assert len({pid for pid, *_ in sockets}) >= 3, sockets  # gcs, raylet, workers, ...
    bad = []
    for pid, proto, local, remote in sockets:
        la, ra = _address(local.split(":")[0]), _address(remote.split(":")[0])
        if not _loopback(la) or not (_loopback(ra) or ra.is_unspecified):
            bad.append((pid, proto, str(la), str(ra)))
    assert not bad, f"non-loopback sockets: {bad}"


def test_grid_matches_four_single_runs(tmp_path, room):
    """2 × 2 vio grid on Ray (2 CPUs) = four hand-run `chimera vio --sequential` commands, to
    the bit (the threaded default is not deterministic)."""
    suite = write_suite(
        tmp_path / "s.yaml", command="vio", datasets=[str(room)],
        grid={"system.sequential": [True], **VIO_GRID}, evaluate=["ate"],
    )  # fmt: skip
    out = tmp_path / "out"
    outcome = run_batch(suite, out, workers=2)
    assert len(outcome.jobs) == 4 and not outcome.failed
    gt = EurocDataset.open(room).ground_truth.trajectory()
    with open(out / "summary.csv") as f:
        table = list(csv.DictReader(f))
    for job, row in zip(outcome.jobs, table, strict=True):
        single = tmp_path / f"single_{job.job_id}"
        cfg = tmp_path / f"config_{job.job_id}.yaml"  # not inside the output folder it makes
        _, feats, lag = job.overrides.values()
        cfg.write_text(
            f"vio:\n  frontend:\n    max_features: {feats}\n  backend:\n    lag_keyframes: {lag}\n"
        )
        with pytest.raises(SystemExit) as e:
            main(
                [
                    "vio",
                    str(room),
                    "--output-dir",
                    str(single),
                    "--config",
                    str(cfg),
                    "--sequential",
                ]
            )
        assert e.value.code in (0, None)
        ours = (out / "jobs" / job.job_id / "output" / "trajectory.tum").read_bytes()
        assert ours == (single / "trajectory.tum").read_bytes()
        expected = ate(gt, load_trajectory(single / "trajectory.tum"), align="se3").stats["rmse"]
        assert float(row["ate_rmse_m"]) == expected
        assert 0 < expected < 0.05  # a working VIO on 3 s of room
        assert float(row["rtf"]) > 0
    assert len({row["ate_rmse_m"] for row in table}) > 1  # the settings matter
    # --resume: nothing left to run, so Ray is not even started
    before = {p: p.read_bytes() for p in out.glob("jobs/*/*.json")}
    again = run_batch(suite, out, resume=True)
    assert again.skipped == 4
    assert {p: p.read_bytes() for p in out.glob("jobs/*/*.json")} == before


def test_worker_killed_mid_job_is_retried(tmp_path, room):
    suite = batch_helpers.retry_suite(tmp_path / "s.yaml", room, max_retries=2)
    out = tmp_path / "out"
    proc = chimera("batch", str(suite), "--output-dir", str(out), "--workers", "1", "--no-progress")
    deadline = time.monotonic() + 240
    killed = batch_helpers.kill_first_attempt(
        out / "jobs", lambda: time.monotonic() < deadline and proc.poll() is None
    )
    _, err = proc.communicate(timeout=300)
    assert killed is not None, err.decode()
    assert proc.returncode == 0, err.decode()
    res = results(out)
    assert sorted(r["attempts"] for r in res.values()) == [1, 2]
    assert {r["status"] for r in res.values()} == {"ok"}
    assert all(r["pid"] != killed for r in res.values())
    with open(out / "summary.csv") as f:
        assert [r["status"] for r in csv.DictReader(f)] == ["ok", "ok"]


def test_failed_job_recorded_and_strict(tmp_path):
    graphs = pose_graphs(tmp_path / "g", 1)
    bad = tmp_path / "broken.g2o"
    bad.write_text("EDGE_SE3:QUAT 0 1 nope\n")
    suite = write_suite(tmp_path / "s.yaml", command="pgo", datasets=[str(graphs[0]), str(bad)])
    out = tmp_path / "out"
    proc = chimera("batch", str(suite), "--output-dir", str(out), "--no-progress")
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err.decode()
    assert "broken.g2o" in err.decode()
    res = {r["dataset"]: r for r in results(out).values()}
    assert res["sphere0"]["status"] == "ok" and res["broken"]["status"] == "failed"
    proc = chimera("batch", str(suite), "--output-dir", str(out), "--no-progress", "--strict")
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 1, err.decode()


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _stop(procs: list[subprocess.Popen[bytes]]) -> None:
    """End the nodes we started, by PID (``ray stop`` would end every Ray on the host)."""
    tree = set()
    for p in procs:
        tree |= _descendants(p.pid)
    for p in procs:
        p.send_signal(signal.SIGTERM)
    for p in procs:
        try:
            p.wait(timeout=20)
        except subprocess.TimeoutExpired:
            p.kill()
    for pid in tree:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


@pytest.mark.slow
def test_two_node_cluster_on_one_machine(tmp_path):
    """A head and a second raylet, each with its own resources, memory and object store; the
    batch joins them with --ray-address and its jobs run on both nodes."""
    ray_cli = str(Path(sys.executable).with_name("ray"))
    port = _free_port()
    node = [
        "--num-cpus=1",
        "--memory=2000000000",
        "--object-store-memory=200000000",
        "--disable-usage-stats",
        "--block",
    ]
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    log = open(tmp_path / "nodes.log", "wb")
    procs = [
        subprocess.Popen(
            [
                ray_cli,
                "start",
                "--head",
                f"--port={port}",
                "--include-dashboard=false",
                '--resources={"head_slot": 1}',
                *node,
            ],
            env=env,
            stdout=log,
            stderr=log,
        )
    ]
    try:
        address = f"127.0.0.1:{port}"
        code = (
            f"import ray; ray.init(address='{address}', logging_level='ERROR'); "
            "print(sum(n['Alive'] for n in ray.nodes()))"
        )
        probe = [sys.executable, "-c", code]
        deadline = time.monotonic() + 120
        while subprocess.run(probe, capture_output=True).returncode != 0:
            assert time.monotonic() < deadline, (tmp_path / "nodes.log").read_text()
            time.sleep(1)
        procs.append(
            subprocess.Popen(
                [ray_cli, "start", f"--address={address}", '--resources={"worker_slot": 1}', *node],
                env=env,
                stdout=log,
                stderr=log,
            )
        )
        while subprocess.run(probe, capture_output=True, text=True).stdout.strip() != "2":
            assert time.monotonic() < deadline, (tmp_path / "nodes.log").read_text()
            time.sleep(1)
        graphs = pose_graphs(tmp_path / "g", 2)
        suite = write_suite(
            tmp_path / "s.yaml",
            command="pgo",
            datasets=[str(g) for g in graphs],
            grid={"pgo.robust": ["pcm", "pcm+gnc"]},
            repeat=2,
        )
        out = tmp_path / "out"
        proc = chimera(
            "batch", str(suite), "--output-dir", str(out), "--ray-address", address, "--no-progress"
        )
        _, err = proc.communicate(timeout=600)
        assert proc.returncode == 0, err.decode()
        res = results(out)
        assert len(res) == 8 and {r["status"] for r in res.values()} == {"ok"}
        assert len({r["node_id"] for r in res.values()}) == 2  # both nodes ran jobs
    finally:
        _stop(procs)
        log.close()
