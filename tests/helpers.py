"""Test helpers: listening sockets of a process tree, from /proc (Linux); checks shared by several test files."""
import os


def _listening_inodes():
    inodes = set()
    for name in ("tcp", "tcp6", "udp", "udp6"):
        try:
            with open(f"/proc/net/{name}") as fh:
                next(fh)
                for line in fh:
                    parts = line.split()
                    state, inode = parts[3], parts[9]
                    # TCP LISTEN is 0A; a bound UDP socket (state 07) also receives from anyone
                    if (name.startswith("tcp") and state == "0A") or (name.startswith("udp") and state == "07"):
                        inodes.add(inode)
        except FileNotFoundError:
            pass
    return inodes


def process_tree(pid):
    pids = {pid}
    changed = True
    while changed:
        changed = False
        for p in os.listdir("/proc"):
            if not p.isdigit() or int(p) in pids:
                continue
            try:
                with open(f"/proc/{p}/stat") as fh:
                    ppid = int(fh.read().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            if ppid in pids:
                pids.add(int(p))
                changed = True
    return pids


def listening_sockets(pid):
    """Listening sockets (inode strings) held by ``pid`` or its descendants."""
    listen = _listening_inodes()
    found = set()
    for p in process_tree(pid):
        try:
            fds = os.listdir(f"/proc/{p}/fd")
        except OSError:
            continue
        for fd in fds:
            try:
                target = os.readlink(f"/proc/{p}/fd/{fd}")
            except OSError:
                continue
            if target.startswith("socket:["):
                inode = target[8:-1]
                if inode in listen:
                    found.add((p, inode))
    return found


def check_interleaved(r):
    """The benches' lab/bare ratio: segments alternate A B B A, every bare segment ran the lab segment's steps,
    and the ratio is mean lab over mean bare throughput, within sane bounds (both loops really stepped)."""
    import numpy as np
    import pytest
    assert r["order"] == ["lab", "bare", "bare", "lab"]
    steps = {s["steps"] for s in r["segments"]}
    assert len(steps) == 1 and steps.pop() > 10
    lab = [s["particle_steps_per_s"] for s in r["segments"] if s["kind"] == "lab"]
    bare = [s["particle_steps_per_s"] for s in r["segments"] if s["kind"] == "bare"]
    assert r["lab_over_bare"] == pytest.approx(np.mean(lab) / np.mean(bare))
    assert 0.2 < r["lab_over_bare"] < 5.0
