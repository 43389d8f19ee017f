"""Network namespaces joined to this one by a veth pair: a link that can be taken down for
real (the kernel drops every packet: no reset, only silence, as out of radio range).

`VethNamespace()` claims a free slot and makes namespace `zf<slot>` with one end of a veth
pair in it (`ns_ip`) and the other end here (`host_ip`), a /30 of 10.231.0.0/16 of the
slot's own; `wrap(argv)` runs a command inside it; `cut()` and `heal()` take the host end
down and up; `close()` deletes both. It needs root and `ip`; `available()` says whether
this machine has them, `missing()` why not.

Slots are claimed by creating the namespace itself (`ip netns add` fails on a name that
exists), so runs at the same time, or a run beside one that crashed and left its namespace
behind, never share a subnet.

`Namespace(prefix)` is a bare namespace, `<prefix><slot>` claimed the same way with only
`lo` in it (up): what `fleet.sim.link_hosts` joins to another by an emulated link.
"""

from __future__ import annotations

import os
import random
import shutil
import subprocess

SLOTS = 16384  # the /30 subnets of 10.231.0.0/16


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=10.0)


def missing() -> str | None:
    """Why network namespaces cannot be made here, or None when they can."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "network namespaces need `ip` (iproute2)"
    return None


def available() -> bool:
    return missing() is None


def subnet_of(slot: int) -> tuple[str, str]:
    """The host end's and the namespace end's address of `slot`'s /30."""
    base = 4 * slot
    prefix = f"10.231.{base // 256}"
    return f"{prefix}.{base % 256 + 1}", f"{prefix}.{base % 256 + 2}"


def claim_slot(prefix: str = "zf") -> int:
    """A slot no namespace holds, claimed by making its namespace `<prefix><slot>`."""
    start = random.randrange(SLOTS)
    for step in range(SLOTS):
        slot = (start + step) % SLOTS
        name = f"{prefix}{slot}"
        made = subprocess.run(
            ["ip", "netns", "add", name], capture_output=True, text=True, timeout=10.0
        )
        if made.returncode == 0:
            return slot
        if "exists" not in made.stderr:
            raise RuntimeError(f"ip netns add {name}: {made.stderr.strip()}")
    raise RuntimeError(f"every network-namespace slot of {prefix}0…{prefix}{SLOTS - 1} is taken")


def wrap_in(name: str, argv: list[str]) -> list[str]:
    """`argv` run inside namespace `name` (`ip netns exec` replaces itself with it)."""
    return ["ip", "netns", "exec", name, *argv]


def namespaces() -> list[str]:
    """The names of the namespaces `ip netns` knows, on this machine now."""
    listed = subprocess.run(
        ["ip", "netns", "list"], capture_output=True, text=True, check=True, timeout=10.0
    )
    return [line.split()[0] for line in listed.stdout.splitlines() if line.strip()]


class Namespace:
    """A network namespace of its own, `<prefix><slot>`, with `lo` up and nothing else;
    `close()` deletes it (the processes still in it keep it until they end)."""

    def __init__(self, prefix: str = "zf") -> None:
        self.slot = claim_slot(prefix)
        self.name = f"{prefix}{self.slot}"
        try:
            _ip("-n", self.name, "link", "set", "lo", "up")
        except BaseException:  # as VethNamespace: nothing left behind
            self.close()
            raise

    def wrap(self, argv: list[str]) -> list[str]:
        """`argv` run inside the namespace (`ip netns exec` replaces itself with it)."""
        return wrap_in(self.name, argv)

    def close(self) -> None:
        subprocess.run(["ip", "netns", "del", self.name], capture_output=True, timeout=10.0)

    def __enter__(self) -> Namespace:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class VethNamespace:
    def __init__(self) -> None:
        self.slot = claim_slot()
        self.name = f"zf{self.slot}"
        self.host_if, self.ns_if = f"zfh{self.slot}", f"zfn{self.slot}"
        self.host_ip, self.ns_ip = subnet_of(self.slot)
        try:
            _ip("link", "add", self.host_if, "type", "veth", "peer", "name", self.ns_if)
            _ip("link", "set", self.ns_if, "netns", self.name)
            _ip("addr", "add", f"{self.host_ip}/30", "dev", self.host_if)
            _ip("link", "set", self.host_if, "up")
            inside = ["netns", "exec", self.name, "ip"]
            _ip(*inside, "addr", "add", f"{self.ns_ip}/30", "dev", self.ns_if)
            _ip(*inside, "link", "set", self.ns_if, "up")
            _ip(*inside, "link", "set", "lo", "up")
        except BaseException:  # a failed or timed-out `ip`, or an interrupt: none left behind
            self.close()
            raise

    def wrap(self, argv: list[str]) -> list[str]:
        """`argv` run inside the namespace (`ip netns exec` replaces itself with it)."""
        return wrap_in(self.name, argv)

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
