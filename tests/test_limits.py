"""limits.memory_bytes (issue 19): the memory budget follows a container's cgroup limit, not only
the host's RAM. Cgroup trees are laid out as real files in the layouts the kernel mounts."""

from __future__ import annotations

import os
from pathlib import Path

from speech_gestures.limits import cgroup_memory_limit, memory_bytes

HOST = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")


def tree(root: Path, files: dict[str, str], cgroup: str) -> tuple[Path, Path]:
    for rel, text in files.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(text + "\n")
    (root / "proc_cgroup").write_text(cgroup)
    return root / "fs", root / "proc_cgroup"


def test_a_v2_container_limit_is_the_memory(tmp_path):
    # Inside a container with a cgroup namespace: the process is at "/", the limit at the mount root.
    fs, proc = tree(tmp_path, {"fs/memory.max": str(700 << 20)}, "0::/\n")
    assert cgroup_memory_limit(fs, proc) == 700 << 20
    assert memory_bytes(fs, proc) == min(HOST, 700 << 20)


def test_the_lowest_limit_of_the_cgroup_and_its_parents_applies(tmp_path):
    fs, proc = tree(tmp_path, {"fs/user.slice/memory.max": str(2 << 30),
                               "fs/user.slice/app.scope/memory.max": "max",
                               "fs/memory.max": "max"}, "0::/user.slice/app.scope\n")
    assert cgroup_memory_limit(fs, proc) == 2 << 30


def test_a_v1_limit_and_v1s_no_limit_value(tmp_path):
    fs, proc = tree(tmp_path, {"fs/memory/docker/abc/memory.limit_in_bytes": str(1 << 30),
                               "fs/memory/memory.limit_in_bytes": "9223372036854771712"},
                    "4:memory:/docker/abc\n3:cpuset:/\n0::/\n")
    assert cgroup_memory_limit(fs, proc) == 1 << 30
    fs, proc = tree(tmp_path / "nolimit", {"fs/memory/memory.limit_in_bytes": "9223372036854771712"},
                    "4:memory:/\n")
    assert cgroup_memory_limit(fs, proc) is None and memory_bytes(fs, proc) == HOST


def test_no_cgroup_filesystem_means_the_hosts_memory(tmp_path):
    assert cgroup_memory_limit(tmp_path / "none", tmp_path / "none") is None
    assert memory_bytes(tmp_path / "none", tmp_path / "none") == HOST


def test_this_machine(tmp_path):
    """The real /proc and /sys of the test machine: never above the host's memory, and equal to
    its own cgroup's limit where one is set."""
    limit = cgroup_memory_limit()
    assert memory_bytes() == (min(HOST, limit) if limit else HOST) > 0


def test_training_step_options_have_ranges():
    """train-vae --micro-batch -1 and --warmup-steps -5 were accepted (the check is cli.py's call)."""
    import pytest

    from speech_gestures.errors import InputError
    from speech_gestures.limits import check

    for name, label, bad in (("micro_batch", "--micro-batch", -1), ("warmup_steps", "--warmup-steps", -5),
                             ("micro_batch", "--micro-batch", 2.5)):
        with pytest.raises(InputError, match=f"{label} must be a whole number from 0"):
            check(name, bad, label)
    assert check("micro_batch", 0, "--micro-batch") == 0 and check("warmup_steps", 500, "--warmup-steps") == 500
