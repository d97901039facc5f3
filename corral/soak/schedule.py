"""A soak's fault schedule: a pure, seeded function of (seed, duration, nemeses, scenario).

In the style of Jepsen's nemeses: the run is cut into slots after a warm-up; each slot
holds one fault window followed by a settle time, so that every fault is healed before
the next one starts and all are healed before the end (a tail of at least
:data:`TAIL_S`).  Kinds are drawn in seeded permutations (every kind once per cycle), the
targets (which agent, which links, which groups, which offset) seeded too.  Times are
simulated seconds from tick 0.

The network kinds become :class:`netem.faults.NetFault` windows (:func:`net_plan`) that
every agent is started with; the others are the injector's to apply
(:mod:`corral.soak.inject`).
"""

from __future__ import annotations

import math
import random
from typing import Literal

import msgspec

from netem.faults import NET_KINDS, NetFault
from wire.bounds import value_bound
from wire.expr import Expr
from wire.scenario import Scenario

__all__ = ["KINDS", "TAIL_S", "WARMUP_S", "Fault", "build_schedule", "delay_bound_s", "net_plan", "parse_nemeses"]

FaultKind = Literal["kill", "pause", "loss", "delay_spike", "duplicate", "reorder", "partition", "clock_offset",
                    "garbage", "disk_full", "recorder_kill"]
#: every nemesis, in the order ``--nemesis all`` lists them
KINDS: tuple[str, ...] = ("kill", "pause", "loss", "delay_spike", "duplicate", "reorder", "partition", "clock_offset",
                          "garbage", "disk_full", "recorder_kill")
WARMUP_S = 8.0  # before the first fault: the swarm settles into containment (paper: error < 0.05 by ~7 s)
TAIL_S = 3.0  # after the last heal: recovery is measured before the end
SLOT_S = 30.0  # a long soak's slot (window + settle); a short one squeezes every kind in once
#: longest window of each kind, s (kill: time dead before the restart; pause: below Zenoh's 10 s lease)
MAX_WINDOW_S = {"kill": 1.0, "pause": 3.0, "loss": 6.0, "delay_spike": 5.0, "duplicate": 6.0, "reorder": 6.0,
                "partition": 6.0, "clock_offset": 6.0, "garbage": 3.0, "disk_full": 6.0, "recorder_kill": 1.0}
#: a kill ends at least this long before the run does: its restart needs the start-up of a new
#: interpreter and filter (2 s on a quiet machine, 9 s seen at load 17) before it can rejoin
KILL_ROOM_S = 20.0
WINDOW_FRACTION = 0.4  # of a slot at most; the rest is settle time (kill: the restart takes seconds)


class Fault(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """One injected fault: what, on whom, when (simulated seconds; healed at ``t_end``).

    ``target``: ``agent-<id>``, ``leaders``, ``recorder``, ``links`` (with ``links``),
    ``groups`` (partition: ``group`` against the other followers), ``all-keys`` (garbage).
    ``value``: delay spike extra delay / clock offset, s.
    """

    kind: FaultKind
    target: str
    t_start: float
    t_end: float
    links: list[list[int]] = []
    group: list[int] = []
    value: float = 0.0


def parse_nemeses(text: str) -> list[str]:
    """``all`` or a comma list of :data:`KINDS`; raises ``ValueError`` naming the unknown one."""
    names = [n.strip() for n in text.split(",") if n.strip()]
    if names == ["all"]:
        return list(KINDS)
    bad = [n for n in names if n not in KINDS]
    if bad or not names:
        raise ValueError(f"--nemesis: unknown {', '.join(bad) or '(none given)'}; choose all or some of "
                         f"{','.join(KINDS)}")
    return list(dict.fromkeys(names))


def delay_bound_s(sc: Scenario) -> float:
    """phi: the largest delay any class can have over the run (Assumption 2's bound)."""
    return max(value_bound(Expr(dc.delay_s), dc.noise_s, sc.run.duration_s)[1] for dc in sc.delay_class)


def _edges(sc: Scenario) -> list[list[int]]:
    return sorted({(int(a), int(b)) for dc in sc.delay_class for a, b in dc.edges})  # type: ignore[misc]


def _fault(kind: str, t0: float, t1: float, rng: random.Random, sc: Scenario, phi_s: float, pause_n: int) -> Fault:
    ids = list(sc.follower_ids)
    edges = [list(e) for e in _edges(sc)]
    if kind in ("kill", "pause"):
        target = "leaders" if kind == "pause" and pause_n % 2 == 1 else f"agent-{rng.choice(ids)}"
        return Fault(kind, target, t0, t1)  # type: ignore[arg-type]
    if kind == "loss":
        return Fault("loss", "links", t0, t1, links=sorted(rng.sample(edges, min(4, len(edges)))))
    if kind == "delay_spike":
        dst = rng.choice(ids)
        return Fault("delay_spike", f"into agent-{dst}", t0, t1, links=[e for e in edges if e[1] == dst],
                     value=round(phi_s + 0.5, 3))
    if kind in ("duplicate", "reorder"):
        return Fault(kind, "all links", t0, t1)  # type: ignore[arg-type]
    if kind == "partition":
        group = sorted(rng.sample(ids, len(ids) // 2))
        return Fault("partition", "groups", t0, t1, group=group)
    if kind == "clock_offset":
        return Fault("clock_offset", f"agent-{rng.choice(ids)}", t0, t1,
                     value=round(rng.choice((-1.0, 1.0)) * rng.uniform(1.0, 3.0), 3))
    if kind == "garbage":
        return Fault("garbage", "all-keys", t0, t1)
    return Fault(kind, "recorder", t0, t1)  # type: ignore[arg-type]  # disk_full, recorder_kill


def build_schedule(seed: int, duration_s: float, nemeses: list[str], sc: Scenario) -> list[Fault]:
    """The faults of a soak, in time order, windows disjoint, each followed by a settle time.

    ``pause`` alternates between an agent and the leaders process; with ``all`` in a short
    soak both come once (the first cycle has a second pause).  Raises ``ValueError`` when
    ``duration_s`` is too short for one of each.
    """
    kinds = list(nemeses)
    if "pause" in kinds:  # an agent's pause and the leaders' pause: both in every cycle
        kinds.insert(kinds.index("pause") + 1, "pause")
    usable = duration_s - WARMUP_S - TAIL_S
    n = max(len(kinds), int(usable // SLOT_S) // len(kinds) * len(kinds))
    slot = usable / n if n else 0.0
    if slot < 2.5:
        raise ValueError(f"--duration {duration_s:g} s is too short for {len(kinds)} faults "
                         f"(needs at least {WARMUP_S + TAIL_S + 2.5 * len(kinds):g} s)")
    rng = random.Random(seed)
    order: list[str] = []
    while len(order) < n:
        cycle = kinds[:]
        rng.shuffle(cycle)
        order += cycle
    order = _kills_early_enough(order[:n], duration_s, slot)
    phi = delay_bound_s(sc)
    out, pauses = [], 0
    for i, kind in enumerate(order[:n]):
        t0 = WARMUP_S + i * slot
        window = min(MAX_WINDOW_S[kind], WINDOW_FRACTION * slot)
        out.append(_fault(kind, round(t0, 3), round(t0 + window, 3), rng, sc, phi, pauses))
        pauses += kind == "pause"
    return out


def _kills_early_enough(order: list[str], duration_s: float, slot: float) -> list[str]:
    """``order`` with every kill whose window would end within :data:`KILL_ROOM_S` of the end swapped
    with the latest earlier fault that is not a kill and leaves the room (deterministic)."""
    order = list(order)
    latest = duration_s - KILL_ROOM_S

    def kill_end(i: int) -> float:
        return WARMUP_S + i * slot + min(MAX_WINDOW_S["kill"], WINDOW_FRACTION * slot)

    for i in range(len(order) - 1, -1, -1):
        if order[i] != "kill" or kill_end(i) <= latest:
            continue
        j = next((j for j in range(i - 1, -1, -1) if order[j] != "kill" and kill_end(j) <= latest), None)
        if j is None:
            raise ValueError(f"--duration {duration_s:g} s leaves no room for a kill to rejoin "
                             f"({KILL_ROOM_S:g} s before the end)")
        order[i], order[j] = order[j], order[i]
    return order


def net_plan(faults: list[Fault], dt: float, seed: int) -> list[NetFault]:
    """The network faults as windows in ticks (what every agent's delay line is started with)."""
    out = []
    for i, f in enumerate(faults):
        if f.kind not in NET_KINDS:
            continue
        k0, k1 = math.ceil(f.t_start / dt - 1e-9), math.ceil(f.t_end / dt - 1e-9)
        sender = int(f.target.rsplit("-", 1)[1]) if f.kind == "clock_offset" else -1
        out.append(NetFault(f.kind, k0, k1, links=f.links, group=f.group, sender=sender, value=f.value,  # type: ignore[arg-type]
                            seed=seed * 1000 + i))
    return out
