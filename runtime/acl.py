"""The router's access control for one run, generated from the scenario.

Zenoh's ``access_control`` (on the router; ``default_permission: "deny"``) filters
every message a client sends the router (*ingress*) and every message the router
sends a client (*egress*) by the client's certificate common name (the process
name, :mod:`corral.pki`), the message type and its key expression.  Per process,
under ``corral/<run>/``:

* **outputs** (``put`` ingress): what it may publish;
* **inputs** (``declare_subscriber`` ingress, ``put`` egress): what it may subscribe to
  and be delivered;
* **token** (``liveliness_token`` ingress): its own ``alive/<proc>``;
* **watch** (``declare_liveliness_subscriber``, ``liveliness_query`` ingress;
  ``liveliness_token``, ``reply`` egress): the tokens it watches;
* **discovery** (``declare_subscriber`` egress on ``corral/<run>/**``, every process):
  the router tells a client which subscriptions exist.  Without it a client's
  publisher believes nobody listens and drops its puts before they leave the process
  (Zenoh's write-side filtering); the subscribers' key expressions (``**`` of the
  recorder, ``agent/*/cmd`` of the world) are wider than any one output key, so the
  rule covers the run's whole key space.  It discloses who subscribes to what, not data.

What each process puts, subscribes to and watches is the run's dataflow table
(:mod:`runtime.dataflow`, which the loops declare their publishers and subscriptions from);
a router of another host (``router-<host>``) may exchange everything of the run (it enforces
its own clients' rules).

What Zenoh cannot express -- the payload -- the receiving node checks: a message's
header sender (and a state's or command's ``agent_id``) must be the process whose
key it came on (``world.loop.WorldLoop.handle``, ``agent.process.loop.AgentLoop.handle``),
and a rejection is counted by the node's codec (reason ``sender``).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, field
from typing import Any

from wire.scenario import Scenario

from .dataflow import LEADERS, dataflow

__all__ = ["Grant", "grants", "acl_config", "main", "LEADERS", "ROUTER_PREFIX"]

ROUTER_PREFIX = "router"  # router-<host>: another host's router, trusted with the whole run's key space


@dataclass
class Grant:
    """What one process (certificate common name) may do on the bus."""

    puts: list[str] = field(default_factory=list)
    subs: list[str] = field(default_factory=list)
    token: str | None = None
    watch: list[str] = field(default_factory=list)


def grants(sc: Scenario, run_id: str, recorder: bool = True, launcher: bool = True) -> dict[str, Grant]:
    """Process name -> :class:`Grant` for a run of ``sc``: the run's dataflow (:func:`runtime.dataflow.dataflow`)."""
    return {proc: Grant(puts=list(f.puts), subs=[i.key for i in f.subs], token=f.token, watch=[i.key for i in f.watch])
            for proc, f in dataflow(sc, run_id, recorder, launcher).items()}


def _rule(rid: str, messages: list[str], flows: list[str], keys: list[str]) -> dict[str, Any]:
    return {"id": rid, "messages": messages, "flows": flows, "permission": "allow", "key_exprs": keys}


def acl_config(sc: Scenario, run_id: str, routers: tuple[str, ...] = (), recorder: bool = True,
               launcher: bool = True) -> dict[str, Any]:
    """The router's ``access_control`` section for a run of ``sc``.

    ``routers``: common names of the other hosts' routers this router links to
    (they may exchange everything under ``corral/<run>/``).
    """
    rules: list[dict[str, Any]] = [_rule("discovery", ["declare_subscriber"], ["egress"], [f"corral/{run_id}/**"])]
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for proc, g in grants(sc, run_id, recorder, launcher).items():
        ids = ["discovery"]
        if g.puts:
            rules.append(_rule(f"{proc}/out", ["put"], ["ingress"], g.puts))
            ids.append(f"{proc}/out")
        if g.subs:
            rules.append(_rule(f"{proc}/in", ["put"], ["egress"], g.subs))
            rules.append(_rule(f"{proc}/sub", ["declare_subscriber"], ["ingress"], g.subs))
            ids += [f"{proc}/in", f"{proc}/sub"]
        if g.token:
            rules.append(_rule(f"{proc}/token", ["liveliness_token"], ["ingress"], [g.token]))
            ids.append(f"{proc}/token")
        if g.watch:
            rules.append(_rule(f"{proc}/watch", ["declare_liveliness_subscriber", "liveliness_query"], ["ingress"],
                               g.watch))
            rules.append(_rule(f"{proc}/seen", ["liveliness_token", "reply"], ["egress"], g.watch))
            ids += [f"{proc}/watch", f"{proc}/seen"]
        subjects.append({"id": proc, "cert_common_names": [proc]})
        policies.append({"id": proc, "rules": ids, "subjects": [proc]})
    if routers:
        everything = ["put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
                      "liveliness_token", "liveliness_query", "declare_liveliness_subscriber"]
        rules.append(_rule("routers", everything, ["ingress", "egress"], [f"corral/{run_id}/**"]))
        subjects.append({"id": "routers", "cert_common_names": list(routers)})
        policies.append({"id": "routers", "rules": ["routers"], "subjects": ["routers"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def main(argv: list[str] | None = None) -> int:
    """``corral acl SCENARIO --run-id RUN [--router router-b ...]``: the access_control JSON on stdout."""
    from wire.scenario import ScenarioError, load_scenario

    p = argparse.ArgumentParser(prog="corral acl", description="The router's access control for a run (JSON).")
    p.add_argument("scenario")
    p.add_argument("--run-id", required=True)
    p.add_argument("--router", action="append", default=[], help="common name of another host's router to trust")
    p.add_argument("--out", default=None, help="write to this file instead of stdout")
    args = p.parse_args(sys.argv[1:] if argv is None else argv)
    try:
        sc = load_scenario(args.scenario)
        text = json.dumps(acl_config(sc, args.run_id, routers=tuple(args.router)), indent=1)
    except (ScenarioError, ValueError) as exc:
        print(f"corral acl: {exc}", file=sys.stderr)
        return 2
    if args.out:
        with open(args.out, "w", encoding="utf-8") as f:
            f.write(text + "\n")
    else:
        print(text)
    return 0
