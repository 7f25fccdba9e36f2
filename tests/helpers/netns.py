"""Hosts as Linux network namespaces: a learner and workers on addresses of their own, joined through a router.

``with Hosts(["learner", "w1", "w2"]) as net:`` makes one namespace per host and one ``router`` namespace, a veth
pair from each host to the router (host ``h``'s link is 198.18.<i>.0/24: the router .1, the host .2, its
default route via .1; 198.18.0.0/15 is the range set aside for network tests, RFC 2544) and IP forwarding in the
router. ``net.run(host, argv)`` is ``argv`` inside that host. The router is where faults live, as on a real
network: :meth:`Hosts.proxy` runs tests/helpers/fault_proxy.py there (latency, jitter), :meth:`Hosts.loss`
drops packets at random (iptables' statistic match: netem is not in every kernel), :meth:`Hosts.rate` caps a
link with tc's token bucket, :meth:`Hosts.link` takes a link down and up. Leaving the block kills every process
left in the namespaces and deletes them. Every address here exists only inside namespaces this made.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

from tests.helpers.daemons import REPO, daemon_env

ROUTER = "router"
NET_PREFIX = "198.18"


def unavailable() -> str | None:
    """Why namespaces cannot be made here (None: they can)."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    for tool in ("ip", "tc", "iptables"):
        if shutil.which(tool) is None:
            return f"no `{tool}` (Debian: iproute2, iptables)"
    probe = f"coma-probe-{os.getpid()}"
    made = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if made.returncode != 0:
        return f"`ip netns add` failed: {made.stderr.strip()}"
    try:
        rule = ["-m", "statistic", "--mode", "random", "--probability", "0.5", "-j", "DROP"]
        drop = subprocess.run(
            ["ip", "netns", "exec", probe, "iptables", "-A", "INPUT", *rule], capture_output=True, text=True
        )
        if drop.returncode != 0:
            return f"iptables' statistic match does not work here: {drop.stderr.strip()}"
    finally:
        subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


def sh(*argv: str) -> None:
    """One set-up command; its stderr in the failure."""
    done = subprocess.run(argv, capture_output=True, text=True, timeout=30)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)}: exit {done.returncode}: {done.stderr.strip()}")


class Hosts:
    """Namespaces named after this process (parallel runs never share one), cleaned up on exit."""

    def __init__(self, hosts: list[str]) -> None:
        self.hosts = list(hosts)
        self.tag = f"coma{os.getpid()}"
        self.procs: list[subprocess.Popen] = []

    def ns(self, host: str) -> str:
        return f"{self.tag}-{host}"

    def addr(self, host: str) -> str:
        """The host's own address."""
        return f"{NET_PREFIX}.{self.hosts.index(host) + 1}.2"

    def gateway(self, host: str) -> str:
        """The router's address on the host's link (where a proxy for that host listens)."""
        return f"{NET_PREFIX}.{self.hosts.index(host) + 1}.1"

    def router_dev(self, host: str) -> str:
        return f"to-{host}"[:15]

    def __enter__(self) -> Hosts:
        try:
            self._make()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _make(self) -> None:
        router = self.ns(ROUTER)
        for name in (router, *map(self.ns, self.hosts)):
            sh("ip", "netns", "add", name)
            sh("ip", "-n", name, "link", "set", "lo", "up")
        sh("ip", "netns", "exec", router, "sysctl", "-q", "-w", "net.ipv4.ip_forward=1")
        for i, host in enumerate(self.hosts, start=1):
            a, b = f"{self.tag}a{i}"[-15:], f"{self.tag}b{i}"[-15:]
            sh("ip", "link", "add", a, "type", "veth", "peer", "name", b)
            sh("ip", "link", "set", a, "netns", self.ns(host))
            sh("ip", "link", "set", b, "netns", router)
            sh("ip", "-n", self.ns(host), "link", "set", a, "name", "eth0")
            sh("ip", "-n", router, "link", "set", b, "name", self.router_dev(host))
            sh("ip", "-n", self.ns(host), "addr", "add", f"{self.addr(host)}/24", "dev", "eth0")
            sh("ip", "-n", router, "addr", "add", f"{self.gateway(host)}/24", "dev", self.router_dev(host))
            sh("ip", "-n", self.ns(host), "link", "set", "eth0", "up")
            sh("ip", "-n", router, "link", "set", self.router_dev(host), "up")
            sh("ip", "-n", self.ns(host), "route", "add", "default", "via", self.gateway(host))

    def argv(self, host: str, argv: list[str]) -> list[str]:
        return ["ip", "netns", "exec", self.ns(host), *argv]

    def popen(self, host: str, argv: list[str], out: Path, err: Path) -> subprocess.Popen:
        """A process inside ``host`` (ROUTER included), tracked so that close() kills it."""
        with open(out, "wb") as o, open(err, "wb") as e:
            proc = subprocess.Popen(
                self.argv(host, argv), cwd=REPO, env=daemon_env(), stdout=o, stderr=e, stdin=subprocess.DEVNULL
            )
        self.procs.append(proc)
        return proc

    def proxy(self, host: str, upstream: str, ports: list[int], log_dir: Path, **faults: float) -> subprocess.Popen:
        """A fault proxy in the router: ``host`` reaches ``upstream``'s ports at its gateway, through the faults."""
        flags = [f"--{key.replace('_', '-')}={value}" for key, value in faults.items()]
        out = log_dir / f"proxy-{host}.out"
        proc = self.popen(
            ROUTER,
            [
                sys.executable,
                "-m",
                "tests.helpers.fault_proxy",
                f"--listen-host={self.gateway(host)}",
                f"--upstream-host={self.addr(upstream)}",
                f"--ports={','.join(map(str, ports))}",
                *flags,
            ],
            out,
            log_dir / f"proxy-{host}.err",
        )
        deadline = time.monotonic() + 30
        while "listening" not in out.read_text():
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"the proxy for {host} did not start: {(log_dir / f'proxy-{host}.err').read_text()}")
            time.sleep(0.05)
        return proc

    def loss(self, fraction: float) -> None:
        """Drop this fraction of the packets the router receives and sends (both legs of a proxied stream)."""
        for chain in ("INPUT", "OUTPUT", "FORWARD"):
            sh(
                *self.argv(ROUTER, ["iptables", "-A", chain]),
                *("-m", "statistic", "--mode", "random", "--probability", str(fraction), "-j", "DROP"),
            )

    def rate(self, host: str, rate: str) -> None:
        """Cap what the router sends to ``host`` (tc tbf, e.g. '8mbit')."""
        sh(
            *self.argv(ROUTER, ["tc", "qdisc", "add", "dev", self.router_dev(host), "root", "tbf"]),
            *("rate", rate, "burst", "32kbit", "latency", "400ms"),
        )

    def link(self, host: str, up: bool) -> None:
        """Take the host's link down (nothing passes either way) or bring it back."""
        sh("ip", "-n", self.ns(ROUTER), "link", "set", self.router_dev(host), "up" if up else "down")

    def close(self) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                proc.kill()
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(timeout=10)
        for name in (self.ns(ROUTER), *map(self.ns, self.hosts)):
            pids = subprocess.run(["ip", "netns", "pids", name], capture_output=True, text=True).stdout.split()
            for pid in pids:
                with contextlib.suppress(ProcessLookupError, ValueError):
                    os.kill(int(pid), signal.SIGKILL)
            subprocess.run(["ip", "netns", "del", name], capture_output=True)
