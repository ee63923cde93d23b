"""--jobs fault run: a worker process killed (SIGKILL) mid-sequence.

usage: PYTHONPATH=. python tests/fault_jobs_kill.py N OUT_JSON
(a measurement, not a test: docs/errors.md "Measured"; the test is tests/test_sequence_faults.py)
"""
import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from fault_common import sequence_folders  # noqa: E402

N = int(sys.argv[1])
root, calib = sequence_folders(N, "fault-")
out = root / "out"
cmd = [sys.executable, "-m", "uwrange", "measure", str(root / "left"), str(root / "right"),
       "--calib", str(calib), "--roi", "40,30,80,60", "--jobs", "2", "--out", str(out),
       "--quiet", "--min-distance", "0.3", "--max-distance", "3"]
p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def rows():
    try:
        with open(out / "results.csv") as f:
            return list(csv.DictReader(f))
    except OSError:
        return []


killed = None
t0 = time.time()
while p.poll() is None and time.time() - t0 < 600:
    if killed is None and len(rows()) >= 5:
        kids = [int(x) for x in Path(f"/proc/{p.pid}/task/{p.pid}/children").read_text().split()]
        workers = [k for k in kids if "spawn_main" in Path(f"/proc/{k}/cmdline").read_text()
                   .replace("\0", " ")]
        if workers:
            killed = workers[0]
            os.kill(killed, signal.SIGKILL)
            at = len(rows())
    time.sleep(0.05)
stdout, stderr = p.communicate(timeout=60)
r = rows()
frames = [int(x["frame"]) for x in r]
doc = {"frames_expected": N, "killed_worker_pid": killed, "killed_after_rows": at if killed else None,
       "exit": p.returncode, "rows": len(r), "unique_frames": len(set(frames)),
       "duplicated": len(frames) - len(set(frames)), "lost": N - len(set(frames)),
       "in_order": frames == sorted(frames),
       "errors_in_csv": sorted({x["error"] for x in r if x["error"]})[:3],
       "stderr_tail": stderr.strip().splitlines()[-2:]}
print(json.dumps(doc, indent=1))
Path(sys.argv[2]).write_text(json.dumps(doc, indent=1))
shutil.rmtree(root, ignore_errors=True)
