"""Bus recorder: CPU per message and bytes per message, JSON re-encode (before) vs msgpack bytes (now).

Both variants run in this process on the same payloads, interleaved over repeats:

* ``json re-encode``: what the recorder did up to 379fc32 on its writer thread --
  full :class:`wire.codec.Codec` decode, then ``msgspec.json.encode`` of the message;
* ``msgpack bytes``: :meth:`corral.record.bus_recorder.WireStamper.stamp` -- a
  header-only peek, the payload written unchanged;
* ``msgpack + default decimation``: the same with ``DEFAULT_DECIMATE``.

Table 1: time of that per-message step (``perf_counter_ns`` around each call, so
~0.1 us of timer overhead is included), min / median / p99 over every message of
every repeat.  Table 2: the writer thread's whole job per message (that step,
``mcap.Writer.add_message``, zstd chunks, summary) as thread CPU time per message,
min / median over repeats, and the file's bytes per recorded message, with the
size of a 900 s paper run at 25 messages per tick (45 000 ticks).

``--zenoh``: the recorder as its own process (``recorder_command``), fed over Zenoh
on loopback by a publisher process that puts the payloads tick by tick at
``--rate`` ticks per second; its CPU time (user + sys, from ``wait4``) minus that of
the same recorder left idle for the same wall time, per received message.  Every
``--tree DIR`` (a checkout, e.g. ``git archive 379fc32 | tar -x -C /tmp/old``) runs
its own recorder, interleaved over the repeats, so before and after are measured
in one session.  Default: this tree, with ``--decimate none`` and with the default.

Payloads: paper-scenario-shaped messages (per tick: a world tick, 10 commands, 10
follower states, 4 leader states; random float64 values, which compress like the
real ones), or ``--recording DIR/recording.mcap`` (the payloads of a real bus
recording, either format).

Usage::

    .venv/bin/python bench/bench_recorder.py [--ticks 2000] [--repeats 5] [--recording R.mcap] [--json out.json]
    .venv/bin/python bench/bench_recorder.py --zenoh [--tree /tmp/old --tree .] [--rate 250] --recording R.mcap
"""

from __future__ import annotations

import argparse
import io
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Callable

import msgspec
import numpy as np
from mcap.writer import CompressionType, Writer

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from corral.record.bus_reader import WireDecoder, is_wire_channel, wire_type_for_key  # noqa: E402
from corral.record.bus_recorder import DEFAULT_DECIMATE, WireStamper, parse_decimate  # noqa: E402
from wire.codec import Codec, encode, header  # noqa: E402
from wire.messages import CmdMsg, StateMsg, TickMsg  # noqa: E402

DT = 0.02
TICKS_900S = 45_000


def paper_like(n_ticks: int, seed: int = 0) -> list[tuple[str, bytes]]:
    """(key, msgpack payload) of ``n_ticks`` ticks shaped like the paper scenario's bus traffic."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n_ticks):
        t = 1.8e9 + k * DT + rng.uniform(0, 1e-3)
        out.append(("corral/b/world/tick", encode(TickMsg(
            hdr=header("world", 11, k, t), t_s=k * DT, q=rng.normal(40, 10, (10, 2)).tolist(),
            dq=rng.normal(0, 1, (10, 2)).tolist(), ob_p=rng.normal(50, 20, (6, 2)).tolist(),
            ob_v=rng.normal(0, 0.1, (6, 2)).tolist(), ob_a=rng.normal(0, 1e-3, (6, 2)).tolist()))))
        for i in range(1, 11):
            out.append((f"corral/b/agent/{i}/cmd", encode(CmdMsg(
                hdr=header(f"agent-{i}", 100 + i, k, t + 1e-3), agent_id=i, tau=rng.normal(0, 3, 2).tolist(),
                mode="nominal" if rng.uniform() < 0.8 else "qp", s=rng.uniform(0, 5000, 8).tolist(),
                step_ns=int(rng.integers(2e5, 9e5)), qp_ns=int(rng.integers(0, 6e5)), stale=0,
                theta_hat=(1.0 + rng.normal(0, 0.01, 3)).tolist()))))
            out.append((f"corral/b/agent/{i}/state", encode(StateMsg(
                hdr=header(f"agent-{i}", 100 + i, k, t + 2e-3), agent_id=i, q=rng.normal(40, 10, 2).tolist(),
                dq=rng.normal(0, 1, 2).tolist(), v=rng.normal(0, 1, 2).tolist()))))
        for j in range(11, 15):
            dq = rng.normal(0, 0.3, 2).tolist()
            out.append((f"corral/b/leader/{j}/state", encode(StateMsg(
                hdr=header("leaders", 99, k, t + 3e-3), agent_id=j, q=rng.normal(60, 10, 2).tolist(), dq=dq, v=dq))))
    return out


def from_recording(path: Path) -> list[tuple[str, bytes]]:
    """(key, msgpack payload) of every wire message of a bus recording (JSON ones re-encoded once here),
    keys moved to the run ``b`` of the bench."""
    from corral.record.recover import read_mcap

    rec, dec = read_mcap(path), WireDecoder()
    out = []
    for m in rec.messages:
        if not is_wire_channel(rec, m.channel_id):
            continue
        ch = rec.channels[m.channel_id]
        key = "corral/b/" + ch.topic.split("/", 2)[2]
        if ch.message_encoding == "msgpack":
            out.append((key, m.data))
        else:
            msg = dec.decode(ch.message_encoding, m.data, ch.topic)
            if msg is not None:
                out.append((key, encode(msg)))
    return out


class JsonReencode:
    """The recorder's conversion up to 379fc32 (its ``BusRecorder._convert``), kept here as the baseline."""

    def __init__(self) -> None:
        self.codec = Codec(max_bytes=256 << 20)

    def route(self, key: str) -> type | None:
        return wire_type_for_key(key)

    def stamp(self, key: str, typ: type, data: bytes) -> list:
        msg = self.codec.decode(data, where=key)
        if msg is None or not isinstance(msg, typ):
            return []
        log_ns = int(round((msg.t_s if isinstance(msg, TickMsg) else msg.hdr.seq * DT) * 1e9))
        return [(key, msgspec.json.encode(msg), max(log_ns, 0), int(msg.hdr.t_send * 1e9))]


def variants() -> dict[str, Callable[[], object]]:
    return {
        "json re-encode (before)": JsonReencode,
        "msgpack bytes (now)": lambda: WireStamper("b", DT),
        "msgpack + default decimation": lambda: WireStamper("b", DT, parse_decimate(DEFAULT_DECIMATE)),
    }


def one_pass(make: Callable[[], object], payloads: list[tuple[str, bytes]], encoding: str
             ) -> tuple[np.ndarray, float, int, int]:
    """(ns per stamp call, writer-thread CPU s, file bytes, messages written) of one recording of ``payloads``."""
    conv = make()
    routes = {key: conv.route(key) for key in {k for k, _ in payloads}}  # type: ignore[attr-defined]
    buf = io.BytesIO()
    per = np.empty(len(payloads), dtype=np.int64)
    stamp = conv.stamp  # type: ignore[attr-defined]
    clock = time.perf_counter_ns
    cpu0 = time.thread_time()
    w = Writer(buf, chunk_size=256 * 1024, compression=CompressionType.ZSTD)
    w.start(profile="", library="bench")
    sid = w.register_schema(name="s", encoding="jsonschema", data=b"{}")
    cids: dict[str, int] = {}
    written = 0
    for i, (key, data) in enumerate(payloads):
        t0 = clock()
        msgs = stamp(key, routes[key], data)
        per[i] = clock() - t0
        for topic, body, log_ns, pub_ns in msgs:
            cid = cids.get(topic)
            if cid is None:
                cid = cids[topic] = w.register_channel(topic=topic, message_encoding=encoding, schema_id=sid)
            w.add_message(channel_id=cid, log_time=log_ns, data=body, publish_time=pub_ns)
            written += 1
    w.finish()
    cpu = time.thread_time() - cpu0
    return per, cpu, len(buf.getvalue()), written


def bench(payloads: list[tuple[str, bytes]], repeats: int) -> list[dict]:
    vs = variants()
    enc = {name: ("json" if name.startswith("json") else "msgpack") for name in vs}
    per: dict[str, list[np.ndarray]] = {v: [] for v in vs}
    cpu: dict[str, list[float]] = {v: [] for v in vs}
    size: dict[str, tuple[int, int]] = {}
    one_pass(vs["msgpack bytes (now)"], payloads[:2000], "msgpack")  # warm-up
    for _ in range(repeats):
        for name, make in vs.items():  # interleaved: drifts of the shared machine hit every variant alike
            p, c, nbytes, written = one_pass(make, payloads, enc[name])
            per[name].append(p)
            cpu[name].append(c)
            size[name] = (nbytes, written)
    n = len(payloads)
    base = "json re-encode (before)"
    base_med = float(np.median(np.concatenate(per[base])))
    base_cpu = statistics.median(cpu[base])
    rows = []
    for name in vs:
        allp = np.concatenate(per[name]) / 1e3
        nbytes, written = size[name]
        rows.append({
            "variant": name, "stamp_us_min": float(allp.min()), "stamp_us_median": float(np.median(allp)),
            "stamp_us_p99": float(np.percentile(allp, 99)), "stamp_ratio": float(np.median(allp)) * 1e3 / base_med,
            "writer_cpu_us_min": min(cpu[name]) / n * 1e6,
            "writer_cpu_us_median": statistics.median(cpu[name]) / n * 1e6,
            "writer_cpu_ratio": statistics.median(cpu[name]) / base_cpu, "messages_in": n, "written": written,
            "file_MB": nbytes / 1e6, "bytes_per_input_msg": nbytes / n,
            "MB_900s": nbytes / n * 25 * TICKS_900S / 1e6,
        })
    return rows


PUBLISHER = r"""
import sys, time
import msgspec
sys.path.insert(0, sys.argv[1])
from runtime.bus import BusConf, open_session
payloads = msgspec.msgpack.decode(open(sys.argv[3], "rb").read())
rate = float(sys.argv[4])
s = open_session(BusConf(listen=(), connect=(sys.argv[2],)))
pubs = {}
for key, _ in payloads:
    if key not in pubs:
        pubs[key] = s.declare_publisher(key)
time.sleep(1.0)
t0, k = time.monotonic(), 0
for key, data in payloads:
    if key.endswith("/world/tick"):  # pace by ticks
        k += 1
        delay = t0 + k / rate - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    pubs[key].put(data)
time.sleep(0.5)
s.put(payloads[0][0].split("/")[0] + "/b/ctl/world", msgspec.msgpack.encode(
    {"kind": "ctl", "hdr": ["world", 0, 0, time.time()], "what": "stop"}))
time.sleep(0.3)
s.close()
"""


def recorder_process(tree: Path, payloads: list[tuple[str, bytes]], rate: float, decimate: list[str] | None,
                     idle: bool) -> tuple[float, float, int]:
    """(CPU s, wall s, messages written) of one recorder process of ``tree`` fed by a publisher process."""
    import os
    import subprocess
    import tempfile

    from runtime.bus import BusConf, free_port, open_session

    with tempfile.TemporaryDirectory() as d:
        out, blob = Path(d) / "run", Path(d) / "payloads.msgpack"
        out.mkdir()
        (out / "scenario.toml").write_text((ROOT / "scenarios" / "paper.toml").read_text())
        blob.write_bytes(msgspec.msgpack.encode(payloads))
        port = free_port()
        hub = open_session(BusConf(listen=(f"tcp/127.0.0.1:{port}",)))  # what the recorder connects to
        try:
            argv = [sys.executable, "-m", "corral.record.bus_recorder", "--run", "b", "--out", str(out),
                    "--connect", f"tcp/127.0.0.1:{port}", "--log-level", "WARNING"]
            for rule in decimate or ():
                argv += ["--decimate", rule]
            env = dict(os.environ, PYTHONPATH=str(tree))
            t0 = time.monotonic()
            rec = subprocess.Popen(argv if not idle else argv + ["--max-s", str(len(payloads) / 25 / rate + 2.8)],
                                   cwd=tree, env=env)
            deadline = time.time() + 30
            while time.time() < deadline and not any(
                    r.ok is not None for r in hub.liveliness().get("corral/b/alive/recorder", timeout=0.5)):
                time.sleep(0.05)
            if not idle:
                pub = subprocess.Popen([sys.executable, "-c", PUBLISHER, str(ROOT), f"tcp/127.0.0.1:{port}", str(blob),
                                        str(rate)], cwd=ROOT)
                pub.wait(timeout=600)
            _pid, _status, ru = os.wait4(rec.pid, 0)
            rec.returncode = 0
            wall = time.monotonic() - t0
        finally:
            hub.close()
        from corral.record.recover import read_mcap

        written = len(read_mcap(out / "recording.mcap").messages)
        return ru.ru_utime + ru.ru_stime, wall, written


def bench_zenoh(trees: list[Path], payloads: list[tuple[str, bytes]], rate: float, repeats: int) -> list[dict]:
    """Recorder process CPU per received message, for every tree (and this tree with and without decimation)."""
    variants: list[tuple[str, Path, list[str] | None]] = []
    for tree in trees:
        if (tree / "corral" / "record" / "bus_reader.py").is_file():  # a tree with --decimate
            variants += [(f"{tree} --decimate none", tree, ["none"]), (f"{tree} (default decimation)", tree, None)]
        else:
            variants.append((f"{tree}", tree, None))
    cpu: dict[str, list[float]] = {v[0]: [] for v in variants}
    idle: dict[str, list[float]] = {v[0]: [] for v in variants}
    written: dict[str, int] = {}
    for _ in range(repeats):
        for name, tree, dec in variants:
            c, _w, n = recorder_process(tree, payloads, rate, dec, idle=False)
            ci, _wi, _ = recorder_process(tree, payloads, rate, dec, idle=True)
            cpu[name].append(c)
            idle[name].append(ci)
            written[name] = n
    n_in = len(payloads)
    base = variants[0][0]
    base_per = statistics.median(c - i for c, i in zip(cpu[base], idle[base])) / n_in
    rows = []
    for name, _tree, _dec in variants:
        per = sorted((c - i) / n_in * 1e6 for c, i in zip(cpu[name], idle[name]))
        rows.append({"variant": name, "cpu_s_median": statistics.median(cpu[name]),
                     "idle_cpu_s_median": statistics.median(idle[name]), "us_per_msg_min": per[0],
                     "us_per_msg_median": statistics.median(per), "ratio": statistics.median(per) / (base_per * 1e6),
                     "written": written[name], "received": n_in})
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--ticks", type=int, default=2000, help="synthetic ticks (25 messages each; default 2000)")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--recording", help="take the payloads from this bus recording instead")
    p.add_argument("--json", help="also write the results here")
    p.add_argument("--zenoh", action="store_true", help="measure recorder processes fed over Zenoh instead")
    p.add_argument("--tree", action="append", help="--zenoh: a checkout whose recorder to run (repeatable)")
    p.add_argument("--rate", type=float, default=250.0, help="--zenoh: ticks per second of the publisher")
    args = p.parse_args(argv)
    from rich.console import Console
    from rich.table import Table

    payloads = from_recording(Path(args.recording)) if args.recording else paper_like(args.ticks)
    src = args.recording or f"{args.ticks} paper-like ticks"
    console = Console(width=160)
    if args.zenoh:
        trees = [Path(t).resolve() for t in (args.tree or [str(ROOT)])]
        zrows = bench_zenoh(trees, payloads, args.rate, args.repeats)
        tz = Table(title=f"recorder process over Zenoh: {len(payloads):,} messages of {src} at {args.rate:g} ticks/s, "
                         f"{args.repeats} repeats (CPU minus an idle recorder's)")
        for col in ("variant", "CPU s", "idle CPU s", "us/msg min", "us/msg median", "ratio", "written"):
            tz.add_column(col, justify="left" if col == "variant" else "right")
        for r in zrows:
            tz.add_row(r["variant"], f"{r['cpu_s_median']:.2f}", f"{r['idle_cpu_s_median']:.2f}",
                       f"{r['us_per_msg_min']:.1f}", f"{r['us_per_msg_median']:.1f}", f"{r['ratio']:.3f}",
                       f"{r['written']:,}")
        console.print(tz)
        if args.json:
            Path(args.json).write_text(json.dumps({"source": src, "zenoh": zrows}, indent=2))
        return 0
    rows = bench(payloads, args.repeats)
    t1 = Table(title=f"recorder per-message step on the writer thread ({len(payloads):,} payloads of {src}, "
                     f"{args.repeats} repeats)")
    for col in ("variant", "min us", "median us", "p99 us", "median ratio"):
        t1.add_column(col, justify="left" if col == "variant" else "right")
    for r in rows:
        t1.add_row(r["variant"], f"{r['stamp_us_min']:.2f}", f"{r['stamp_us_median']:.2f}", f"{r['stamp_us_p99']:.2f}",
                   f"{r['stamp_ratio']:.3f}")
    console.print(t1)
    t2 = Table(title="writer thread, whole job (step + mcap add_message + zstd chunks): CPU per message, file size")
    for col in ("variant", "CPU us/msg min", "CPU us/msg median", "CPU ratio", "written", "file MB", "B per msg in",
                "900 s run MB (25 msg/tick)"):
        t2.add_column(col, justify="left" if col == "variant" else "right")
    for r in rows:
        t2.add_row(r["variant"], f"{r['writer_cpu_us_min']:.2f}", f"{r['writer_cpu_us_median']:.2f}",
                   f"{r['writer_cpu_ratio']:.3f}", f"{r['written']:,}", f"{r['file_MB']:.2f}",
                   f"{r['bytes_per_input_msg']:.1f}", f"{r['MB_900s']:.0f}")
    console.print(t2)
    if args.json:
        Path(args.json).write_text(json.dumps({"source": src, "rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
