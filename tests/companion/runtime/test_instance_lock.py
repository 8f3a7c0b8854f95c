"""One instance per link: flock on a lock file keyed by the link."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from companion.runtime.instance_lock import (
    InstanceLock,
    InstanceLocked,
    link_key,
    lock_path,
    runtime_directory,
)


def test_a_second_lock_on_the_same_link_is_refused_naming_the_holder(tmp_path):
    first = InstanceLock("udpin://127.0.0.1:14540", tmp_path)
    first.acquire()
    try:
        before = first.path.read_text()
        with pytest.raises(InstanceLocked, match=rf"pid {os.getpid()}\) already serves link"):
            InstanceLock("udpin://0.0.0.0:14540", tmp_path).acquire()  # same port, any host
        assert first.path.read_text() == before == f"{os.getpid()}\n"  # left as it was
        InstanceLock("udpin://127.0.0.1:14541", tmp_path).acquire()  # another link is fine
    finally:
        first.release()
    with InstanceLock("udpin://127.0.0.1:14540", tmp_path) as again:
        assert again.held
    assert not again.held


def test_the_lock_dies_with_its_process(tmp_path):
    code = (
        "import sys\n"
        "from companion.runtime.instance_lock import InstanceLock\n"
        f"InstanceLock('serial:///dev/ttyAMA0:921600', {str(tmp_path)!r}).acquire()\n"
        "print('locked', flush=True)\n"
        "sys.stdin.read()\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "locked"
        with pytest.raises(InstanceLocked, match=f"pid {proc.pid}"):
            InstanceLock("serial:///dev/ttyAMA0:57600", tmp_path).acquire()
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for stream in (proc.stdin, proc.stdout):
            if stream is not None:
                stream.close()
    with InstanceLock("serial:///dev/ttyAMA0:57600", tmp_path):
        pass  # free again, the stale file notwithstanding


def test_keys_and_directories():
    assert link_key("udpin://0.0.0.0:14540") == link_key("udpin://127.0.0.1:14540")
    assert link_key("udpin://127.0.0.1:14540") != link_key("udpout://127.0.0.1:14540")
    assert link_key("tcpin://0.0.0.0:5760") == "tcpin-5760"
    assert link_key("serial:///dev/ttyAMA0:921600") == link_key("serial:///dev/ttyAMA0")
    assert runtime_directory({"RUNTIME_DIRECTORY": "/run/hippo:/run/x"}) == Path("/run/hippo")
    assert runtime_directory({"XDG_RUNTIME_DIR": "/run/user/1000"}) == Path("/run/user/1000")
    assert runtime_directory({}) == Path("/tmp")
    path = lock_path("udpin://127.0.0.1:14540", "/run/hippo")
    assert path.parent == Path("/run/hippo") and path.name.startswith("hippo-link-udpin-14540-")


def test_an_unusable_directory_is_a_clear_error(tmp_path):
    with pytest.raises(InstanceLocked, match="cannot open the instance lock"):
        InstanceLock("udpin://127.0.0.1:1", tmp_path / "missing").acquire()
    target = tmp_path / "elsewhere"
    target.write_text("")
    link = lock_path("udpin://127.0.0.1:2", tmp_path)
    link.symlink_to(target)  # no following a planted symlink (e.g. in /tmp)
    with pytest.raises(InstanceLocked, match="cannot open"):
        InstanceLock("udpin://127.0.0.1:2", tmp_path).acquire()
