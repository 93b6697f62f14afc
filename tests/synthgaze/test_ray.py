"""The Ray backend: byte-identity with the local pool, a killed worker (retried by Ray, or the run
failing and a rerun resuming) and the one-line error without the extra.

A local Ray instance (``ray.init(num_cpus=2)``) starts once for the module; its sessions go under
a short temporary ``RAY_TMPDIR`` (Ray's Unix sockets live there). Skipped where Ray is not
installed (``pip install 'synthgaze[ray]'``), except the missing-extra test.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from gfie import layout
from synthgaze.make.maker import GenerationError
from synthgaze.run import ray_cluster
from tests.conftest import TINY_ARGS, hash_tree, make_tiny, unused_port

REPO = Path(__file__).resolve().parents[2]

try:
    import ray
except ImportError:
    ray = None

needs_ray = pytest.mark.skipif(ray is None, reason="ray is not installed (pip install 'synthgaze[ray]')")


def dying_task(k: int, marker: str):
    """A Ray task in place of :func:`synthgaze.run.ray_cluster._chunk_task`: it makes and writes its
    chunk's frames as that one does, but the first task that creates the file ``marker`` ends its
    process (as a kill would) once ``k`` of its frames are written. (A closure: Ray ships it by
    value to its worker processes.)"""

    def task(config, specs, chunk):
        import os

        def claim() -> bool:
            try:
                os.close(os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
            except FileExistsError:
                return False
            return True

        outcomes = []
        for outcome in ray_cluster._maker_for(config, specs).produce_many(chunk):
            outcomes.append(outcome)
            if len(outcomes) == k and claim():
                os._exit(1)
        return outcomes

    return task


@pytest.fixture(scope="module")
def ray_instance():
    """A local Ray instance with 2 CPUs for the module's tests."""
    tmp = tempfile.mkdtemp(prefix="r", dir="/tmp")  # short: Ray's socket paths must stay < 108 bytes
    old = os.environ.get("RAY_TMPDIR")
    os.environ["RAY_TMPDIR"] = tmp
    ray.init(num_cpus=2, include_dashboard=False, logging_level="WARNING")
    try:
        yield ray
    finally:
        ray.shutdown()
        if old is None:
            os.environ.pop("RAY_TMPDIR", None)
        else:
            os.environ["RAY_TMPDIR"] = old
        shutil.rmtree(tmp, ignore_errors=True)


@needs_ray
def test_ray_backend_is_byte_identical_to_the_local_pool(ray_instance, tmp_path, tiny_hashes):
    out = make_tiny(tmp_path / "ray", backend="ray", workers=2)
    assert hash_tree(out) == tiny_hashes
    # One task at a time (other chunks, other worker processes): the same bytes again.
    out1 = make_tiny(tmp_path / "ray1", backend="ray", workers=1)
    assert hash_tree(out1) == tiny_hashes


@needs_ray
def test_a_killed_worker_is_retried_by_ray_and_leaves_the_same_bytes(ray_instance, tmp_path, tiny_hashes,
                                                                     monkeypatch):
    marker = tmp_path / "died"
    monkeypatch.setattr(ray_cluster, "_chunk_task", dying_task(2, str(marker)))
    out = make_tiny(tmp_path / "retried", backend="ray", workers=2)
    assert marker.exists()  # a worker process did end in a task, after writing 2 of its frames
    assert hash_tree(out) == tiny_hashes


@needs_ray
def test_a_run_whose_worker_died_past_its_retries_resumes_byte_identical(ray_instance, tmp_path, tiny_hashes,
                                                                          monkeypatch):
    marker = tmp_path / "died"
    real_task = ray_cluster._chunk_task
    monkeypatch.setattr(ray_cluster, "_chunk_task", dying_task(3, str(marker)))
    monkeypatch.setattr(ray_cluster, "MAX_RETRIES", 0)
    out = tmp_path / "resumed"
    with pytest.raises(GenerationError, match="run the same command again to resume"):
        make_tiny(out, backend="ray", workers=2)
    assert marker.exists()
    kept = len(layout.scan_frames(out))
    assert 3 <= kept < 40  # the dead task's first frames at least, not the whole run
    monkeypatch.setattr(ray_cluster, "_chunk_task", real_task)
    make_tiny(out, backend="ray", workers=2)
    assert hash_tree(out) == tiny_hashes


@needs_ray
def test_an_existing_two_node_cluster_makes_the_same_bytes(ray_instance, tmp_path, tiny_hashes):
    """``generate.py --backend ray --address HOST:PORT`` on a cluster that was already running:
    two Ray nodes of one CPU each (two raylets on this machine, as on two machines), so the
    two tasks at a time of ``--workers 2`` run on both; the output is the local pool's."""
    from ray.cluster_utils import Cluster

    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    try:
        cluster.add_node(num_cpus=1)
        cluster.wait_for_nodes(timeout=300)  # (a loaded machine starts a raylet slowly)
        out = tmp_path / "cluster"
        r = subprocess.run([sys.executable, "generate.py", *TINY_ARGS, "--out", str(out), "--backend", "ray",
                            "--address", cluster.address, "--workers", "2", "--quiet"],
                           cwd=REPO, capture_output=True, text=True, timeout=600, check=False)
    finally:
        cluster.shutdown()
    assert r.returncode == 0, r.stderr[-3000:]
    assert hash_tree(out) == tiny_hashes


@needs_ray
@pytest.mark.parametrize("address, message", [
    ("CLOSED", "cannot connect to a Ray cluster at '127.0.0.1:"),
    ("headnode", "--address must be 'auto' or the head node's HOST:PORT"),
    ("10.0.0.1:http", "--address must be 'auto' or the head node's HOST:PORT"),
])
def test_an_address_where_no_head_answers_is_a_one_line_error(tmp_path, address, message):
    """A closed port fails at once, in one line (Ray alone would retry it for minutes); so does an
    address that is not HOST:PORT. Nothing is written."""
    if address == "CLOSED":
        address = f"127.0.0.1:{unused_port()}"
    out = tmp_path / "none"
    r = subprocess.run([sys.executable, "generate.py", *TINY_ARGS, "--out", str(out), "--backend", "ray",
                        "--address", address, "--quiet"], cwd=REPO, capture_output=True, text=True, timeout=300,
                       check=False)
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and message in r.stderr
    assert not out.exists()


def test_without_ray_the_backend_is_a_one_line_error(tmp_path):
    out = tmp_path / "none"
    code = ("import sys; sys.modules['ray'] = None\n"
            "from synthgaze.cli import main\n"
            f"raise SystemExit(main([*{list(TINY_ARGS)!r}, '--out', {str(out)!r}, '--backend', 'ray'], "
            "prog='generate.py', default_command='generate'))\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=300,
                       check=False)
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
    assert "pip install 'synthgaze[ray]'" in r.stderr
    assert not out.exists()


def test_address_without_the_ray_backend_is_a_usage_error(tmp_path, capsys):
    from synthgaze import cli

    code = cli.main([*TINY_ARGS, "--out", str(tmp_path / "x"), "--address", "auto"], prog="generate.py",
                    default_command="generate")
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "--backend ray" in err
    assert not (tmp_path / "x").exists()


LISTENING = """
import json, os, sys
from synthgaze.run import ray_cluster
ray_cluster.connect(None)
import ray, psutil  # psutil: Ray's own copy
session = ray._private.worker._global_node.get_session_dir_path()
found = []
for p in psutil.process_iter(["cmdline"]):
    try:
        cmd = p.info["cmdline"] or []
        if p.pid == os.getpid() or any(session in c or os.environ["RAY_TMPDIR"] in c for c in cmd):
            found += [[p.name(), c.laddr.ip, c.laddr.port] for c in p.net_connections("inet")
                      if c.status == psutil.CONN_LISTEN]
    except (psutil.Error, OSError):
        pass
print(json.dumps({"gcs": ray.get_runtime_context().gcs_address, "listening": found,
                  "env": os.environ.get("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER")}))
ray_cluster.disconnect()
"""


@needs_ray
def test_a_local_instance_listens_on_the_loopback_address_only(tmp_path):
    """Ray's cluster API has no authentication: the instance that --backend ray starts without
    --address must not be reachable from the network."""
    tmp = tempfile.mkdtemp(prefix="r", dir="/tmp")  # short: Ray's socket paths must stay < 108 bytes
    try:
        env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
        r = subprocess.run([sys.executable, "-c", LISTENING], cwd=REPO, capture_output=True, text=True,
                           timeout=300, check=False, env={**env, "RAY_TMPDIR": tmp})
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    assert r.returncode == 0, r.stderr[-3000:]
    got = __import__("json").loads(r.stdout.strip().splitlines()[-1])
    assert got["gcs"].startswith("127.0.0.1:") and got["env"] is None
    names = {name for name, _ip, _port in got["listening"]}
    assert {"gcs_server", "raylet"} <= names, got
    assert all(ip in ("127.0.0.1", "::ffff:127.0.0.1") for _n, ip, _p in got["listening"]), got
