#!/usr/bin/env python3
"""Two "hosts" on one machine: the corral nodes split over two Linux network namespaces.

Host A (namespace ``corral-<tag>-a``, address 10.231.0.1/24) runs the world, listening
on ``tcp/10.231.0.1:7447``, and the leaders; host B (``corral-<tag>-b``, 10.231.0.2/24)
runs the ten follower agents, which connect to A over a veth pair -- the only link
between the two, optionally shaped by a tc qdisc on both ends (``--delay-ms``: netem;
``--rate-mbit`` alone: tbf, for kernels built without netem).  Every node runs by hand
as in ``deploy/README.md`` (``corral world``/``corral agent``), lockstep clock, one run
id, each listening on its own host's address, and writes its end-of-run report to
``OUT/reports``.  The digest of that run is then
compared with the in-process run of the same scenario, duration and seed
(``corral run --transport inproc``): lockstep must reproduce it bit for bit whatever the
network does.

Needs root (``ip netns``, ``ip link``, ``tc``).  Every wait is bounded; every child is
killed and both namespaces (with the veth pair) are deleted on every exit path,
including Ctrl-C and SIGTERM (a SIGKILLed demo still takes its nodes with it, by
``PR_SET_PDEATHSIG``, but leaves the namespaces: ``ip netns del corral-<tag>-a``).  Exit status: 0 if the run succeeded and the digests
agree, 1 if not, 2 for a usage error (e.g. not root).

    sudo .venv/bin/python deploy/netns_demo.py --duration 10 --out runs/netns
    sudo .venv/bin/python deploy/netns_demo.py --duration 10 --rate-mbit 2    # a slow link
    sudo .venv/bin/python deploy/netns_demo.py --duration 10 --delay-ms 5     # where netem exists
    sudo .venv/bin/python deploy/netns_demo.py --duration 10 --secure         # routers, mutual TLS, ACL

``--secure``: one router per host (``router-a`` on A listening on ``tls/10.231.0.1:7447``,
``router-b`` on B on ``tls/10.231.0.2:7447`` and linked to ``router-a``), every node a
client of its own host's router, every link mutual TLS, and each router enforcing the
run's access control for its own clients (``corral acl``; the other host's router is
trusted with the run's key space).  One CA issues per-host certificate sets:
``OUT/pki-a`` holds ``ca.crt`` and the keys of router-a, world and leaders only,
``OUT/pki-b`` those of router-b and the agents; the CA's key stays in ``OUT/pki-ca``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from corral.processes import die_with_parent

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "scenarios" / "paper.toml"
NS_PREFIX = "corral-"  # every namespace this script creates starts with it (the test checks for leftovers)
WORLD_PORT = 7447
GRACE_S = 5.0  # after a failure: time for the other nodes to notice the abort and exit by themselves
TERM_S = 3.0  # after SIGTERM, before SIGKILL
CMD_TIMEOUT_S = 10.0  # any single ip/tc command


@dataclass(frozen=True)
class Topology:
    """Names and addresses of the two emulated hosts (all of them live only inside the namespaces)."""

    tag: str
    ns_a: str
    ns_b: str
    veth_a: str
    veth_b: str
    addr_a: str = "10.231.0.1"
    addr_b: str = "10.231.0.2"
    prefix_len: int = 24

    @property
    def world_endpoint(self) -> str:
        return f"tcp/{self.addr_a}:{WORLD_PORT}"


def topology(tag: str) -> Topology:
    """Unique names for a run; interface names must fit IFNAMSIZ (15 characters)."""
    short = tag[-10:]
    return Topology(tag, f"{NS_PREFIX}{tag}-a", f"{NS_PREFIX}{tag}-b", f"cr{short}a", f"cr{short}b")


def sh(*cmd: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    """Run one short system command (bounded); with ``check`` a failure (or timeout) raises with its stderr."""
    try:
        r = subprocess.run(list(cmd), capture_output=True, text=True, timeout=CMD_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        r = subprocess.CompletedProcess(list(cmd), -1, "", f"timed out after {CMD_TIMEOUT_S:.0f} s")
    if check and r.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)}: exit {r.returncode}: {r.stderr.strip()}")
    return r


def create_hosts(topo: Topology, delay_ms: float, rate_mbit: float) -> None:
    """Two namespaces joined by a veth pair created directly inside them (never in the root namespace)."""
    sh("ip", "netns", "add", topo.ns_a)
    sh("ip", "netns", "add", topo.ns_b)
    sh("ip", "link", "add", topo.veth_a, "netns", topo.ns_a, "type", "veth", "peer", "name", topo.veth_b,
       "netns", topo.ns_b)
    for ns, dev, addr in ((topo.ns_a, topo.veth_a, topo.addr_a), (topo.ns_b, topo.veth_b, topo.addr_b)):
        sh("ip", "-n", ns, "link", "set", "lo", "up")  # nodes on one host still talk over their loopback
        sh("ip", "-n", ns, "addr", "add", f"{addr}/{topo.prefix_len}", "dev", dev)
        sh("ip", "-n", ns, "link", "set", dev, "up")
        if delay_ms > 0 or rate_mbit > 0:
            try:
                sh("ip", "netns", "exec", ns, "tc", "qdisc", "add", "dev", dev, "root", *qdisc(delay_ms, rate_mbit))
            except RuntimeError as exc:
                if "kind is unknown" in str(exc):  # e.g. a VM kernel built without CONFIG_NET_SCH_NETEM
                    raise RuntimeError(f"{exc} -- this kernel has no such qdisc; without netem use "
                                       "--delay-ms 0 (and --rate-mbit for a tbf rate limit)") from None
                raise


def qdisc(delay_ms: float, rate_mbit: float) -> list[str]:
    """The tc qdisc of each veth end: netem for a delay (both ends, so the round trip is 2 x delay_ms),
    else tbf for a bare rate limit (queueing delay that grows with the traffic; tbf is in kernels
    built without sch_netem)."""
    if delay_ms > 0:
        return ["netem", "delay", f"{delay_ms}ms"] + (["rate", f"{rate_mbit}mbit"] if rate_mbit > 0 else [])
    # burst: at least one MTU-sized frame per tick of the kernel's timer; latency bounds the queue
    return ["tbf", "rate", f"{rate_mbit}mbit", "burst", "16kb", "latency", "2s"]


def destroy_hosts(topo: Topology) -> list[str]:
    """Kill whatever still runs in the namespaces, delete the veth pair and the namespaces.

    Never raises: returns the problems, so that clean-up always goes to the end."""
    problems = []
    for ns in (topo.ns_a, topo.ns_b):
        r = sh("ip", "netns", "pids", ns, check=False)
        for pid in r.stdout.split() if r.returncode == 0 else []:
            try:
                os.kill(int(pid), signal.SIGKILL)
                problems.append(f"killed leftover pid {pid} in {ns}")
            except ProcessLookupError:
                pass
    # deleting one end deletes the pair; it would also go with its namespace, but only once that is empty
    sh("ip", "-n", topo.ns_a, "link", "del", topo.veth_a, check=False)
    for ns in (topo.ns_a, topo.ns_b):
        if ns in list_namespaces():
            r = sh("ip", "netns", "del", ns, check=False)
            if r.returncode != 0:
                problems.append(f"ip netns del {ns}: {r.stderr.strip()}")
    return problems


def list_namespaces(prefix: str = NS_PREFIX) -> list[str]:
    """Names of the network namespaces starting with ``prefix`` (``ip netns list`` appends ids)."""
    r = sh("ip", "netns", "list", check=False)
    return [line.split()[0] for line in r.stdout.splitlines() if line.startswith(prefix)]


@dataclass
class Child:
    """One node, started in a namespace in its own process group."""

    name: str
    proc: subprocess.Popen[bytes]
    log: IO[bytes]
    log_path: Path

    def stop(self, sig: int) -> None:
        if self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, sig)
            except ProcessLookupError:
                pass

    def tail(self) -> str:
        try:
            lines = self.log_path.read_text(errors="replace").strip().splitlines()
        except OSError:
            return ""
        return lines[-1] if lines else ""


def start(name: str, ns: str, argv: list[str], logs: Path) -> Child:
    logs.mkdir(parents=True, exist_ok=True)
    path = logs / f"{name}.log"
    f = open(path, "wb")
    proc = subprocess.Popen(["ip", "netns", "exec", ns, *argv], stdout=f, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, cwd=ROOT, start_new_session=True, preexec_fn=die_with_parent)
    return Child(name, proc, f, path)


def stop_all(kids: list[Child]) -> None:
    """SIGTERM every group still running, then SIGKILL after TERM_S; always returns."""
    for c in kids:
        c.stop(signal.SIGTERM)
    deadline = time.monotonic() + TERM_S
    for c in kids:
        try:
            c.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            c.stop(signal.SIGKILL)
            try:
                c.proc.wait(timeout=TERM_S)
            except subprocess.TimeoutExpired:
                pass
        c.log.close()


def wait_all(kids: list[Child], timeout_s: float) -> str:
    """Wait until every child has exited; "" or why not (a child failed, or the timeout).

    On the first non-zero exit the others get GRACE_S to stop on the world's abort."""
    deadline = time.monotonic() + timeout_s
    failure = ""
    while True:
        running = [c for c in kids if c.proc.poll() is None]
        if not running:
            return failure
        if not failure:
            bad = [c for c in kids if c.proc.returncode not in (None, 0)]
            if bad:
                failure = "; ".join(f"{c.name} exited {c.proc.returncode} ({c.tail()})" for c in bad)
                deadline = min(deadline, time.monotonic() + GRACE_S)
        if time.monotonic() > deadline:
            return failure or f"timed out after {timeout_s:.0f} s; still running: {', '.join(c.name for c in running)}"
        time.sleep(0.1)  # polling interval of a bounded wait


def node_commands(topo: Topology, scenario: Path, args: argparse.Namespace,
                  out: Path) -> list[tuple[str, str, list[str]]]:
    """(name, namespace, argv) of every node.  Each node listens on its own host's address;
    a listen on loopback would gossip locators the other host cannot reach.  With
    ``--implicit-listen`` only the world gets ``--listen`` and the others rely on the
    default (a peer that connects off-host listens on every interface)."""
    from wire.scenario import load_scenario

    py = [sys.executable, "-m", "corral.cli"]
    common = [str(scenario), "--run-id", args.run_id, "--clock", "lockstep", "--duration", repr(args.duration),
              "--seed", str(args.seed), "--wait-timeout", repr(args.wait_timeout), "--report-dir", str(out / "reports"),
              "--log-level", "INFO"]
    world_ep = topo.world_endpoint
    listen_a = [] if args.implicit_listen else ["--listen", f"tcp/{topo.addr_a}:0"]
    listen_b = [] if args.implicit_listen else ["--listen", f"tcp/{topo.addr_b}:0"]
    cmds = [("world", topo.ns_a, py + ["world", *common, "--listen", world_ep, "--out", str(out), "--viewer", "none"]),
            ("leaders", topo.ns_a, py + ["world", "--leaders", "all", *common, *listen_a, "--connect", world_ep])]
    for f in load_scenario(str(scenario)).follower:
        cmds.append((f"agent-{f.id}", topo.ns_b, py + ["agent", "--id", str(f.id), *common, *listen_b,
                                                       "--connect", world_ep]))
    return cmds


ROUTERS = ("router-a", "router-b")


def secure_setup(topo: Topology, scenario: Path, args: argparse.Namespace, out: Path) -> dict[str, Path]:
    """One CA (OUT/pki-ca), per-host certificate sets OUT/pki-a, OUT/pki-b, each router's ACL (OUT/acl-<r>.json)."""
    from corral.pki import Pki, init_ca, issue
    from runtime.acl import acl_config
    from wire.scenario import load_scenario

    sc = load_scenario(str(scenario))
    ca = Pki(out / "pki-ca")
    init_ca(ca, days=1)
    hosts = {"a": (topo.addr_a, ["router-a", "world", "leaders"]),
             "b": (topo.addr_b, ["router-b"] + [f"agent-{i}" for i in sc.follower_ids])}
    dirs = {}
    for host, (addr, names) in hosts.items():
        d = out / f"pki-{host}"
        d.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ca.ca, d / "ca.crt")
        for n in names:
            issue(ca, n, (addr,) if n.startswith("router") else (), days=1)
            for suffix in (".crt", ".key"):
                shutil.copy2(ca.dir / f"{n}{suffix}", d / f"{n}{suffix}")  # copy2 keeps the key's 0600
        dirs[host] = d
    for r in ROUTERS:
        other = tuple(x for x in ROUTERS if x != r)
        (out / f"acl-{r}.json").write_text(json.dumps(acl_config(sc, args.run_id, routers=other, recorder=False,
                                                                 launcher=False)))
    return dirs


def secure_commands(topo: Topology, scenario: Path, args: argparse.Namespace,
                    out: Path) -> list[tuple[str, str, list[str]]]:
    """(name, namespace, argv) of the two routers and every node of the secure configuration."""
    from wire.scenario import load_scenario

    dirs = secure_setup(topo, scenario, args, out)
    py = [sys.executable, "-m", "corral.cli"]
    common = [str(scenario), "--run-id", args.run_id, "--clock", "lockstep", "--duration", repr(args.duration),
              "--seed", str(args.seed), "--wait-timeout", repr(args.wait_timeout), "--report-dir", str(out / "reports"),
              "--log-level", "INFO", "--mode", "client"]
    ep_a, ep_b = f"tls/{topo.addr_a}:{WORLD_PORT}", f"tls/{topo.addr_b}:{WORLD_PORT}"

    def router(name: str, ns: str, ep: str, host: str, connect: list[str]) -> tuple[str, str, list[str]]:
        return (name, ns, py + ["router", "--listen", ep, *connect, "--pki", str(dirs[host]), "--cert-name", name,
                                "--acl", str(out / f"acl-{name}.json"), "--acl-log",
                                "--acl-count", str(out / "logs" / f"{name}-acl.json")])

    def tls(host: str, name: str, ep: str) -> list[str]:
        return ["--connect", ep, "--pki", str(dirs[host]), "--cert-name", name]

    cmds = [router("router-a", topo.ns_a, ep_a, "a", []),
            router("router-b", topo.ns_b, ep_b, "b", ["--connect", ep_a]),
            ("world", topo.ns_a, py + ["world", *common, *tls("a", "world", ep_a), "--out", str(out),
                                       "--viewer", "none"]),
            ("leaders", topo.ns_a, py + ["world", "--leaders", "all", *common, *tls("a", "leaders", ep_a)])]
    for f in load_scenario(str(scenario)).follower:
        name = f"agent-{f.id}"
        cmds.append((name, topo.ns_b, py + ["agent", "--id", str(f.id), *common, *tls("b", name, ep_b)]))
    return cmds


def inproc_reference(scenario: Path, duration: float, seed: int, out: Path, timeout_s: float) -> dict:
    """The in-process run of the same scenario, duration and seed (its summary.json)."""
    cmd = [sys.executable, "-m", "corral.cli", "run", str(scenario), "--transport", "inproc", "--duration",
           repr(duration), "--seed", str(seed), "--out", str(out), "--viewer", "none", "--quiet", "--uncertified"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, cwd=ROOT)
    if r.returncode != 0:
        raise RuntimeError(f"in-process reference failed ({r.returncode}): {r.stderr.strip()[-500:]}")
    return json.loads((out / "summary.json").read_text())


def collect(scenario: Path, args: argparse.Namespace, out: Path, kids: list[Child], wall_s: float,
            failure: str) -> dict:
    """The launcher's summary (digest, messages, processes) from the reports the nodes wrote."""
    from corral.run_summary import build_summary
    from runtime.conf import RunOptions
    from wire.codec import Codec
    from wire.derived import n_ticks
    from wire.messages import ReportMsg
    from wire.overrides import with_overrides
    from wire.scenario import load_scenario

    codec = Codec(max_bytes=64 << 20)
    reports = {}
    for path in sorted((out / "reports").glob("*.msgpack")):
        rep = codec.decode(path.read_bytes(), ReportMsg, str(path))
        if rep is not None:
            reports[rep.proc] = rep
    sc = with_overrides(load_scenario(str(scenario)), duration_s=args.duration, seed=args.seed)
    n = n_ticks(sc)
    if not failure and ("world" not in reports or reports["world"].status != "ok"):
        failure = "no successful report from the world"
    exits = [(c.name, c.proc.returncode, f"exit {c.proc.returncode}") for c in kids if c.name not in ROUTERS]
    return build_summary(sc, RunOptions(clock="lockstep"), reports, exits, wall_s, n, failure, [])


def _raise_exit(signum: int, _frame: object) -> None:
    raise SystemExit(128 + signum)  # SIGTERM/SIGHUP: unwind through the finally blocks like Ctrl-C does


def run_demo(args: argparse.Namespace) -> dict:
    """Build the hosts, run the nodes, tear everything down; returns the result (also OUT/netns_summary.json)."""
    scenario = Path(args.scenario).resolve()
    out = Path(args.out).resolve()
    (out / "reports").mkdir(parents=True, exist_ok=True)  # the nodes write their reports there, but do not create it
    topo = topology(args.run_id)
    taken = [ns for ns in (topo.ns_a, topo.ns_b) if ns in list_namespaces()]
    if taken:  # checked before the try: the clean-up below must never delete another run's namespaces
        raise RuntimeError(f"network namespace(s) {', '.join(taken)} already exist (another run with this --run-id?)")
    kids: list[Child] = []
    failure = ""
    try:
        create_hosts(topo, args.delay_ms, args.rate_mbit)
        t_start = time.monotonic()
        cmds = secure_commands if args.secure else node_commands
        for name, ns, argv in cmds(topo, scenario, args, out):
            kids.append(start(name, ns, argv, out / "logs"))
        # the routers serve until stopped: the run is over when the nodes are
        failure = wait_all([c for c in kids if c.name not in ROUTERS], args.timeout)
        routers_gone = [c.name for c in kids if c.name in ROUTERS and c.proc.poll() is not None]
        if routers_gone and not failure:
            failure = f"router(s) {', '.join(routers_gone)} exited before the end of the run"
        wall = time.monotonic() - t_start
    finally:
        # a second Ctrl-C must not cut the clean-up short
        old = {s: signal.signal(s, signal.SIG_IGN) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
        try:
            stop_all(kids)
            problems = destroy_hosts(topo)
        finally:
            for s, h in old.items():
                signal.signal(s, h)
    summary = collect(scenario, args, out, kids, wall, failure)
    t0 = time.monotonic()  # the reference runs after the hosts are gone: it never competes with the nodes
    ref = inproc_reference(scenario, args.duration, args.seed, out / "inproc", args.timeout)
    inproc_wall = time.monotonic() - t0
    agents = [c.name for c in kids if c.name.startswith("agent-")]
    world_stats = summary.get("processes", {}).get("world", {}).get("stats", {})
    result = {
        "ok": bool(summary["status"] == "ok" and summary["digest"] == ref["digest"]),
        "status": summary["status"], "failure": summary["failure"],
        "digest_netns": summary["digest"], "digest_inproc": ref["digest"],
        "digests_equal": summary["digest"] == ref["digest"],
        "duration_s": summary["duration_s"], "steps": summary["steps"], "seed": args.seed,
        "delay_ms_each_way": args.delay_ms, "rate_mbit": args.rate_mbit, "wall_s": round(wall, 2),
        "world_loop_wall_s": round(float(world_stats.get("loop_wall_s", 0.0)), 2),
        "inproc_wall_s": round(inproc_wall, 2), "messages": summary["messages"],
        "world_tick_p50_us": world_stats.get("tick_p50_us"),
        "hosts": {"a": {"netns": topo.ns_a, "addr": topo.addr_a, "nodes": ["world", "leaders"]},
                  "b": {"netns": topo.ns_b, "addr": topo.addr_b, "nodes": agents}},
        "cleanup_problems": problems, "run_id": args.run_id, "secure": bool(args.secure),
        "security": _security(out, kids) if args.secure else None,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=str))
    (out / "netns_summary.json").write_text(json.dumps(result, indent=1))
    return result


def _security(out: Path, kids: list[Child]) -> dict:
    """Each router's ACL counts and exit status (the routers were stopped with SIGTERM: exit 0 if clean)."""
    res = {}
    for r in ROUTERS:
        path = out / "logs" / f"{r}-acl.json"
        counts = json.loads(path.read_text()) if path.is_file() else None
        rc = next((c.proc.returncode for c in kids if c.name == r), None)
        res[r] = {"rc": rc, "denied": None if counts is None else counts["denied"]}
    return res


def print_result(r: dict) -> None:
    m = r["messages"]
    print(f"netns demo {r['run_id']}: {r['hosts']['a']['netns']} ({r['hosts']['a']['addr']}: world, leaders) <-veth-> "
          f"{r['hosts']['b']['netns']} ({r['hosts']['b']['addr']}: {len(r['hosts']['b']['nodes'])} agents), "
          f"tc: delay {r['delay_ms_each_way']} ms each way, rate "
          f"{str(r['rate_mbit']) + ' Mbit/s' if r['rate_mbit'] else 'unlimited'}")
    print(f"  status        {r['status']}" + (f" ({r['failure']})" if r["failure"] else ""))
    print(f"  simulated     {r['duration_s']:.2f} s, {r['steps']} ticks, seed {r['seed']}, lockstep")
    print(f"  digest netns  {r['digest_netns']}")
    print(f"  digest inproc {r['digest_inproc']}  -> {'EQUAL' if r['digests_equal'] else 'DIFFERENT'}")
    print(f"  wall          {r['wall_s']:.2f} s (world loop {r['world_loop_wall_s']:.2f} s; "
          f"in-process {r['inproc_wall_s']:.2f} s)")
    print(f"  messages      sent {m['sent']}, delivered {m['delivered']}, dropped {m['dropped']}, "
          f"rejected {m['rejected']}, late {m['late']}")
    if r.get("security"):
        print("  security      mutual TLS, router per host; ACL denied " + ", ".join(
            f"{k}: {v['denied']}" for k, v in r["security"].items()))
    if r["cleanup_problems"]:
        print(f"  clean-up      {'; '.join(r['cleanup_problems'])}")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    if os.geteuid() != 0:
        print("netns_demo: needs root (ip netns/ip link/tc); run it with sudo", file=sys.stderr)
        return 2
    if not args.run_id:
        args.run_id = f"{os.getpid()}"
    if args.out is None:
        args.out = str(ROOT / "runs" / f"netns-{args.run_id}")
    signal.signal(signal.SIGTERM, _raise_exit)
    signal.signal(signal.SIGHUP, _raise_exit)
    try:
        result = run_demo(args)
    except KeyboardInterrupt:
        print("netns_demo: interrupted; children stopped, namespaces deleted", file=sys.stderr)
        return 130
    except (RuntimeError, subprocess.TimeoutExpired) as exc:
        print(f"netns_demo: {exc}", file=sys.stderr)
        return 1
    print_result(result)
    return 0 if result["ok"] else 1


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="netns_demo.py", description=__doc__.split("\n\n")[0])
    p.add_argument("scenario", nargs="?", default=str(PAPER), help="scenario TOML (default: scenarios/paper.toml)")
    p.add_argument("--duration", type=float, default=10.0, help="simulated seconds (default 10)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--delay-ms", type=float, default=0.0, help="netem delay on each end of the veth (0: none)")
    p.add_argument("--rate-mbit", type=float, default=0.0, help="rate limit of each end of the veth, Mbit/s "
                   "(netem rate with --delay-ms, else tbf; 0: none)")
    p.add_argument("--secure", action="store_true", help="a router per host, linked; mutual TLS; access control")
    p.add_argument("--implicit-listen", action="store_true",
                   help="give only the world --listen; the others use the default listen endpoint")
    p.add_argument("--run-id", default="", help="run id, also the namespaces' tag (default: this process's pid)")
    p.add_argument("--out", default=None, help="output directory (default runs/netns-<run-id>)")
    p.add_argument("--timeout", type=float, default=180.0, help="bound on the whole multi-host run, seconds")
    p.add_argument("--wait-timeout", type=float, default=20.0, help="the nodes' bound on any single wait")
    return p


if __name__ == "__main__":
    sys.exit(main())
