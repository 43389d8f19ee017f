"""A network namespace joined to this one by a veth pair, for a partition taken down for real.

`VethNamespace()` makes namespace `zf<pid>` with one end of a veth pair in it
(10.231.N.2/30) and the other end here (10.231.N.1/30); `wrap(argv)` runs a command inside
it; `cut()` and `heal()` take the host end's link down and up (the kernel drops every
packet: no reset, only silence, as out of radio range). `close()` deletes both. It needs
root and `ip`; `available()` says whether this machine has them.
"""

from __future__ import annotations

import os
import shutil
import subprocess


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=10.0)


def available() -> bool:
    return os.geteuid() == 0 and shutil.which("ip") is not None


class VethNamespace:
    def __init__(self) -> None:
        pid = os.getpid()
        self.name = f"zf{pid}"
        self.host_if, self.ns_if = f"zfh{pid % 100000}", f"zfn{pid % 100000}"
        subnet = pid % 250 + 1
        self.host_ip, self.ns_ip = f"10.231.{subnet}.1", f"10.231.{subnet}.2"
        _ip("netns", "add", self.name)
        try:
            _ip("link", "add", self.host_if, "type", "veth", "peer", "name", self.ns_if)
            _ip("link", "set", self.ns_if, "netns", self.name)
            _ip("addr", "add", f"{self.host_ip}/30", "dev", self.host_if)
            _ip("link", "set", self.host_if, "up")
            inside = ["netns", "exec", self.name, "ip"]
            _ip(*inside, "addr", "add", f"{self.ns_ip}/30", "dev", self.ns_if)
            _ip(*inside, "link", "set", self.ns_if, "up")
            _ip(*inside, "link", "set", "lo", "up")
        except subprocess.CalledProcessError:
            self.close()
            raise

    def wrap(self, argv: list[str]) -> list[str]:
        """`argv` run inside the namespace (`ip netns exec` replaces itself with it)."""
        return ["ip", "netns", "exec", self.name, *argv]

    def cut(self) -> None:
        _ip("link", "set", self.host_if, "down")

    def heal(self) -> None:
        _ip("link", "set", self.host_if, "up")

    def close(self) -> None:
        subprocess.run(["ip", "link", "del", self.host_if], capture_output=True, timeout=10.0)
        subprocess.run(["ip", "netns", "del", self.name], capture_output=True, timeout=10.0)

    def __enter__(self) -> VethNamespace:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
