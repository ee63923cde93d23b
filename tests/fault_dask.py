"""Dask fault runs: a worker killed (SIGKILL) mid-sequence, and a scheduler that goes away.

usage: PYTHONPATH=. python tests/fault_dask.py N OUT_JSON
(a measurement, not a test: docs/errors.md "Measured"; pytest does not collect it)

1. ``measure --scheduler local --dask-workers 2``: after 5 rows one Dask worker process is
   killed; the nanny starts a new one (the worker plugin builds its pipeline) and the lost
   task is run again.
2. ``dask scheduler`` and one ``dask worker`` started here, ``measure --scheduler tcp://...``;
   after 5 rows the scheduler is killed: the run must end with one line naming the failure,
   and ``results.csv`` be complete up to the last finished frame.
"""
import csv
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from fault_common import sequence_folders  # noqa: E402

N = int(sys.argv[1])
root, calib = sequence_folders(N, "fault-dask-")
BIN = Path(sys.executable).parent


def rows(out):
    try:
        with open(out / "results.csv") as f:
            return list(csv.DictReader(f))
    except OSError:
        return []


def descendants(pid):
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        kids = []
        # Every thread's children: the LocalCluster spawns its workers from a thread.
        for task in Path(f"/proc/{p}/task").glob("*"):
            try:
                kids += [int(x) for x in (task / "children").read_text().split()]
            except OSError:
                pass
        out += kids
        todo += kids
    return out


def cmdline(pid):
    try:
        return Path(f"/proc/{pid}/cmdline").read_text().replace("\0", " ")
    except OSError:
        return ""


def run(scheduler, out, kill):
    cmd = [sys.executable, "-m", "uwrange", "measure", str(root / "left"), str(root / "right"),
           "--calib", str(calib), "--roi", "40,30,80,60", "--scheduler", scheduler,
           "--dask-workers", "2", "--out", str(out), "--quiet", "--min-distance", "0.3",
           "--max-distance", "3"]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    killed, at, t0 = None, None, time.time()
    while p.poll() is None and time.time() - t0 < 600:
        if killed is None and len(rows(out)) >= 5 and kill is not None:
            killed = kill(p)
            at = len(rows(out)) if killed else None
        time.sleep(0.05)
    stdout, stderr = p.communicate(timeout=120)
    r = rows(out)
    frames = [int(x["frame"]) for x in r]
    return {"frames_expected": N, "killed": killed, "killed_after_rows": at, "exit": p.returncode,
            "rows": len(r), "unique_frames": len(set(frames)),
            "duplicated": len(frames) - len(set(frames)), "lost": N - len(set(frames)),
            "in_order": frames == sorted(frames),
            "errors_in_csv": sorted({x["error"] for x in r if x["error"]})[:3],
            "stderr_tail": stderr.strip().splitlines()[-8:]}


def kill_local_worker(p):
    """One Dask worker process of the LocalCluster: a process that this run spawned (the
    LocalCluster's nannies are threads of the run, their workers spawned processes)."""
    workers = [k for k in descendants(p.pid) if "multiprocessing" in cmdline(k)
               and "resource_tracker" not in cmdline(k)]
    if not workers:
        return None
    os.kill(workers[0], signal.SIGKILL)
    return workers[0]


doc = {"local_worker_killed": run("local", root / "out1", kill_local_worker)}

with socket.socket() as s:
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
address = f"tcp://127.0.0.1:{port}"
sched = subprocess.Popen([str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                          "--no-dashboard"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
worker = subprocess.Popen([str(BIN / "dask"), "worker", address, "--nthreads", "1",
                           "--no-dashboard"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                          env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])})
time.sleep(8)


def kill_scheduler(p):
    os.kill(sched.pid, signal.SIGKILL)
    return sched.pid


doc["scheduler_killed"] = run(address, root / "out2", kill_scheduler)
for proc in (worker, sched):
    proc.kill()
print(json.dumps(doc, indent=1))
Path(sys.argv[2]).write_text(json.dumps(doc, indent=1))
shutil.rmtree(root, ignore_errors=True)
