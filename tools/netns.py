"""Two hosts on one machine: two network namespaces joined by a veth pair (iproute2, as root).

The LLC's host gets `.1` of a /24 and the HLC's `.2`; each namespace has its loopback up. The
namespaces share the file system (a run directory, the plant's memory in /dev/shm), nothing of
the network: what the daemons say to each other goes over TCP on the veth pair, as between two
machines. Names and the subnet are taken from the process id, so two runs side by side (a test
suite on two workers) never share one.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass


class NamespacesUnavailable(Exception):
    """This machine cannot make the namespaces (not root, no iproute2, or the kernel refuses)."""


@dataclass(frozen=True)
class TwoHosts:
    llc_ns: str
    hlc_ns: str
    llc_addr: str  # the LLC host's address, as the HLC dials it

    def run_in(self, ns: str) -> list[str]:
        """The argv prefix that runs a command in namespace `ns`."""
        return ["ip", "netns", "exec", ns]


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True)


@contextmanager
def two_hosts(tag: str | None = None) -> Iterator[TwoHosts]:
    """The two namespaces for the `with` block, removed after it (also on an error)."""
    if os.geteuid() != 0 or shutil.which("ip") is None:
        raise NamespacesUnavailable("needs root and iproute2 (ip netns) for two network namespaces")
    tag = tag or f"{os.getpid() % 100000}"
    llc_ns, hlc_ns = f"r3llc{tag}", f"r3hlc{tag}"
    subnet = f"10.77.{int(tag) % 250}"
    try:
        _ip("netns", "add", llc_ns)
        _ip("netns", "add", hlc_ns)
        _ip("link", "add", f"r3a{tag}", "type", "veth", "peer", "name", f"r3b{tag}")
    except subprocess.CalledProcessError as exc:
        _remove(llc_ns, hlc_ns)
        raise NamespacesUnavailable(f"network namespaces unavailable here: {exc.stderr.strip()}") from None
    try:
        for ns, dev, addr in ((llc_ns, f"r3a{tag}", f"{subnet}.1"), (hlc_ns, f"r3b{tag}", f"{subnet}.2")):
            _ip("link", "set", dev, "netns", ns)
            _ip("-n", ns, "addr", "add", f"{addr}/24", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
            _ip("-n", ns, "link", "set", "lo", "up")
        yield TwoHosts(llc_ns, hlc_ns, f"{subnet}.1")
    finally:
        _remove(llc_ns, hlc_ns)


def _remove(*names: str) -> None:
    for ns in names:  # deleting a namespace takes its end of the veth pair, and so both ends
        subprocess.run(["ip", "netns", "del", ns], capture_output=True)
