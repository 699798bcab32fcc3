"""Two hosts on one machine: network namespaces joined by a veth pair, with a lossy or cut link.

Each namespace has only its end of the veth (198.18.0.0/24, a benchmarking range that routes
nowhere) and its own loopback, so DDS must discover and talk across the link as between two
machines.  Loss and partitions are nftables rules on each side's outgoing veth (this kernel
has no netem): ``numgen random mod 100 < P drop`` drops P % of the packets, a plain ``drop``
cuts the link.  Needs root, ``ip`` (iproute2) and, for faults, ``nft`` (nftables).
"""
from __future__ import annotations

import os
import shutil
import subprocess

ADDRESSES = ("198.18.0.1/24", "198.18.0.2/24")
TABLE = "fleetlink"


class NetnsUnavailable(RuntimeError):
    """Namespaces cannot be made here (not root, no iproute2): say why, skip."""


def _run(*cmd: str) -> None:
    subprocess.run(list(cmd), check=True, capture_output=True, text=True, timeout=20)


class TwoHosts:
    """``with TwoHosts(tag) as hosts:`` namespaces ``hosts.a`` and ``hosts.b``; removed on exit,
    whatever happened.  ``multicast``: a multicast route on the link (SUBNET discovery works);
    without it only static peers join the two sides."""

    def __init__(self, tag: str, multicast: bool = True):
        if shutil.which("ip") is None:
            raise NetnsUnavailable("no `ip` command (iproute2) to create network namespaces")
        if os.geteuid() != 0:
            raise NetnsUnavailable("creating network namespaces needs root")
        self.a, self.b = f"fleet{tag}a", f"fleet{tag}b"
        self.devs = {self.a: f"fl{tag}a"[:15], self.b: f"fl{tag}b"[:15]}   # interface names: 15 characters
        self.multicast = multicast
        self.loss_pct = 0
        self.cut = False
        self._made: list[str] = []

    def __enter__(self) -> "TwoHosts":
        try:
            for ns in (self.a, self.b):
                _run("ip", "netns", "add", ns)
                self._made.append(ns)
            _run("ip", "link", "add", self.devs[self.a], "type", "veth", "peer", "name", self.devs[self.b])
            for ns, addr in zip((self.a, self.b), ADDRESSES):
                dev = self.devs[ns]
                _run("ip", "link", "set", dev, "netns", ns)
                _run("ip", "-n", ns, "addr", "add", addr, "dev", dev)
                _run("ip", "-n", ns, "link", "set", dev, "up")
                _run("ip", "-n", ns, "link", "set", "lo", "up")
                if self.multicast:                # SUBNET discovery (SPDP) needs a route over the link
                    _run("ip", "-n", ns, "route", "add", "224.0.0.0/4", "dev", dev)
        except subprocess.CalledProcessError as exc:
            self.close()
            raise NetnsUnavailable(f"cannot create network namespaces here: {exc.stderr.strip() or exc}") from None
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        for ns in self._made:                     # deleting a namespace removes its end of the veth
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=20)
        self._made = []

    @staticmethod
    def faults_available() -> str | None:
        """None if loss and partitions can be made, else why not."""
        return None if shutil.which("nft") else "no `nft` command (nftables) to drop packets"

    def address(self, ns: str) -> str:
        return ADDRESSES[0 if ns == self.a else 1].split("/")[0]

    def exec_prefix(self, ns: str) -> list[str]:
        return ["ip", "netns", "exec", ns]

    def _apply(self) -> None:
        """Rewrite both sides' rules from ``loss_pct`` and ``cut`` (both directions alike)."""
        for ns in (self.a, self.b):
            nft = [*self.exec_prefix(ns), "nft"]
            subprocess.run([*nft, "delete", "table", "inet", TABLE], capture_output=True, timeout=20)
            if not (self.cut or self.loss_pct):
                continue
            _run(*nft, "add", "table", "inet", TABLE)
            _run(*nft, "add", "chain", "inet", TABLE, "out", "{ type filter hook output priority 0 ; }")
            rule = ["oifname", self.devs[ns]]
            if self.cut:
                _run(*nft, "add", "rule", "inet", TABLE, "out", *rule, "drop")
            else:
                _run(*nft, "add", "rule", "inet", TABLE, "out", *rule, "numgen", "random", "mod", "100",
                     "<", str(int(self.loss_pct)), "drop")

    def set_loss(self, percent: int) -> None:
        """Drop ``percent`` % of the packets leaving each side (random, independent)."""
        if not 0 <= percent <= 100:
            raise ValueError(f"loss {percent} %: expected 0..100")
        self.loss_pct = int(percent)
        self._apply()

    def partition(self, cut: bool) -> None:
        """Cut the link both ways (``True``) or heal it (back to the loss set before)."""
        self.cut = bool(cut)
        self._apply()
