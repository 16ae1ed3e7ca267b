"""Load test of the robot link (TCP line protocol) against the HTTP map, in one run.

Starts ``eyetohand serve --robot-port`` in a subprocess (loopback only,
free ports, temporary data folder), stores one calibration of the paper's
Table 1 (model ``paper``, no optimizer), then runs ``--clients`` threads,
each on its own TCP connection, each sending ``--requests``
``MAP <id> <u> <v>`` lines back to back (one request in flight per
connection, as a robot program would: send, wait for the reply, next).
The clients share one asyncio event loop in this process (Python threads
would add the GIL's hand-over, up to 5 ms, to the measured tail).
Every reply is checked against :meth:`Calibration.map` (within 0.5e-6 mm,
the reply's resolution) and :meth:`Calibration.inside`; anything else counts
as an error.  Then the same clients, pixels and counts go to
``POST /api/calibrations/{id}/map`` (one point per request, keep-alive
connections, a minimal HTTP/1.1 client on the same loop) on the same server.  Latency is measured by the client, request
written to reply read.

The goal: with 8 clients x 1,000 requests, no error and p99 <= 5 ms on the
robot link (run ``--repeats`` times; the median is reported).

``python -m benchmarks robotlink [-- --clients 8 --requests 1000 --repeats 3]``
"""

from __future__ import annotations

import argparse
import asyncio
import http.client
import json
import os
import platform
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.bench_service import free_port, latency_summary, start_server as start_service

RESULTS = Path(__file__).resolve().parent / "results"
GOAL_P99_MS = 5.0


def start_server(data_dir: str) -> tuple[subprocess.Popen, int, int]:
    """``eyetohand serve --robot-port`` (bench_service's start-up): (process, HTTP port, robot port)."""
    rport = free_port()
    proc, port = start_service(data_dir, robot_port=rport)
    return proc, port, rport


def _cpu_seconds(pid: int) -> float | None:
    """CPU time (user + system) the process ``pid`` has used so far (Linux /proc), else None."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


def _run(clients: int, work) -> dict:
    """Run the coroutine ``work(k, lat, errors, first_error)`` for ``clients`` connections at once, on one
    asyncio event loop (one client thread: no GIL hand-over between client threads in the latencies)."""
    lat: list[list[float]] = [[] for _ in range(clients)]
    errors = [0] * clients
    first_error: list[str] = []

    async def body(k: int) -> None:
        try:
            await work(k, lat[k], errors, first_error)
        except Exception as exc:  # noqa: BLE001 - counted, the run goes on
            errors[k] += 1
            if not first_error:
                first_error.append(repr(exc))

    async def everyone() -> float:
        t0 = time.perf_counter()
        await asyncio.gather(*(body(k) for k in range(clients)))
        return time.perf_counter() - t0

    with asyncio.Runner(loop_factory=_loop_factory()) as runner:
        wall = runner.run(everyone())
    return latency_summary(lat, errors, first_error, wall)


def _loop_factory():
    """uvloop's event loop when installed (as the server uses), else asyncio's."""
    try:
        import uvloop
    except ImportError:
        return None
    return uvloop.new_event_loop


async def _open(port: int) -> tuple[asyncio.StreamReader, asyncio.StreamWriter]:
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    writer.get_extra_info("socket").setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return reader, writer


def run_tcp(rport: int, cid: str, uv: np.ndarray, expect: np.ndarray, inside: np.ndarray, clients: int) -> dict:
    async def work(k, mine, errors, first_error):
        reader, writer = await _open(rport)
        lines = [f"MAP {cid} {u!r} {v!r}\n".encode() for u, v in uv[k].tolist()]
        replies = []
        for line in lines:
            t0 = time.perf_counter()
            writer.write(line)
            replies.append(await asyncio.wait_for(reader.readline(), 10))
            mine.append(time.perf_counter() - t0)
        writer.close()
        for i, reply in enumerate(replies):       # checked after the timed loop, to keep the client light
            parts = reply.split()
            ok = len(parts) == 5 and parts[0] == b"OK"
            if ok:
                xyz = np.array([float(p) for p in parts[1:4]])
                ok = bool(np.all(np.abs(xyz - expect[k][i]) <= 0.5e-6 * (1 + 1e-9))) \
                    and (parts[4] == b"1") == bool(inside[k][i])
            if not ok:
                errors[k] += 1
                if not first_error:
                    first_error.append(repr(reply[:200]))
    return _run(clients, work)


def run_http(port: int, cid: str, uv: np.ndarray, expect: np.ndarray, inside: np.ndarray, clients: int) -> dict:
    """The same requests as ``POST /api/calibrations/{id}/map`` (HTTP/1.1 keep-alive, written by hand: a
    minimal client so that the client's own cost is about that of the TCP client)."""
    async def work(k, mine, errors, first_error):
        reader, writer = await _open(port)
        reqs = []
        for u, v in uv[k].tolist():
            body = json.dumps({"points": [{"u": u, "v": v}]}).encode()
            reqs.append(f"POST /api/calibrations/{cid}/map HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n"
                        f"Content-Type: application/json\r\nContent-Length: {len(body)}\r\n\r\n".encode() + body)
        replies = []
        for req in reqs:
            t0 = time.perf_counter()
            writer.write(req)
            head = await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), 10)
            n = 0
            for h in head.split(b"\r\n")[1:]:
                if h[:15].lower() == b"content-length:":
                    n = int(h[15:])
            data = await asyncio.wait_for(reader.readexactly(n), 10)
            mine.append(time.perf_counter() - t0)
            replies.append((head, data))
        writer.close()
        for i, (head, data) in enumerate(replies):
            ok = head.startswith(b"HTTP/1.1 200 ")
            if ok:
                p = json.loads(data)["points"][0]
                ok = bool(np.all(np.abs(np.array([p["x"], p["y"], p["z"]]) - expect[k][i]) <= 1e-9)) \
                    and p["inside"] == bool(inside[k][i])
            if not ok:
                errors[k] += 1
                if not first_error:
                    first_error.append(f"{head[:40]!r}: {data[:200]!r}")
    return _run(clients, work)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_robotlink", description=__doc__.split("\n")[0])
    ap.add_argument("--clients", type=int, default=8)
    ap.add_argument("--requests", type=int, default=1000, help="MAP requests per client")
    ap.add_argument("--repeats", type=int, default=3, help="runs of each scenario (median reported)")
    ap.add_argument("--out", default=str(RESULTS), help="folder for robotlink.md and robotlink.json")
    args = ap.parse_args(argv or [])
    if args.clients < 1 or args.requests < 1 or args.repeats < 1:
        print("--clients, --requests and --repeats must be >= 1", file=sys.stderr)
        return 2

    import eyetohand
    from eyetohand import Calibration

    load_before = os.getloadavg()
    rows = []
    with tempfile.TemporaryDirectory(prefix="eyetohand-bench-") as data_dir:
        proc, port, rport = start_server(data_dir)
        try:
            conn = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
            conn.request("POST", "/api/calibrations", json.dumps(
                {"pairs": eyetohand.data.datasets.paper().calibration.to_records(), "model": "paper",
                 "optimizer": "none"}).encode(), {"Content-Type": "application/json"})
            r = conn.getresponse()
            data = r.read()
            if r.status != 201:
                raise RuntimeError(f"could not create the calibration: {r.status} {data[:300]!r}")
            cid = json.loads(data)["id"]
            conn.request("GET", f"/api/calibrations/{cid}")
            cal = Calibration.from_dict(json.loads(conn.getresponse().read()))
            conn.close()
            rng = np.random.default_rng(0)
            uv = rng.uniform([0, 0], [1600, 1600], size=(args.clients, args.requests, 2))
            expect = cal.map(uv.reshape(-1, 2)).reshape(args.clients, args.requests, 3)
            inside = cal.inside(uv.reshape(-1, 2)).reshape(args.clients, args.requests)
            # warm-up (imports, the calibration's cache, the thread pools), not measured
            small = uv[:2, :50]
            run_tcp(rport, cid, small, expect[:2, :50], inside[:2, :50], 2)
            run_http(port, cid, small, expect[:2, :50], inside[:2, :50], 2)
            for rep in range(args.repeats):       # interleaved, so both see the same machine load
                for proto, fn, p in (("robot link (TCP)", run_tcp, rport), ("HTTP map", run_http, port)):
                    for clients in (1, args.clients):
                        cpu0 = _cpu_seconds(proc.pid)
                        res = fn(p, cid, uv[:clients], expect[:clients], inside[:clients], clients)
                        cpu1 = _cpu_seconds(proc.pid)
                        res.update(protocol=proto, clients=clients, run=rep + 1,
                                   server_cpu_us_per_request=None if cpu0 is None or cpu1 is None
                                   else (cpu1 - cpu0) / res["requests"] * 1e6)
                        rows.append(res)
                        print(f"{proto:17s} {clients} client(s), run {rep + 1}: {res['requests_per_s']:8.0f} req/s  "
                              f"p50 {res['p50_ms']:.3f} ms  p99 {res['p99_ms']:.3f} ms  max {res['max_ms']:.1f} ms  "
                              f"server CPU {res['server_cpu_us_per_request'] or float('nan'):.0f} us/request  "
                              f"errors {res['errors']}", flush=True)
        finally:
            proc.terminate()
            try:
                proc.wait(5)
            except subprocess.TimeoutExpired:
                proc.kill()
    load_after = os.getloadavg()

    def median(proto: str, clients: int) -> dict:
        rs = [r for r in rows if r["protocol"] == proto and r["clients"] == clients]
        return {"protocol": proto, "clients": clients, "runs": len(rs), "requests_per_run": rs[0]["requests"],
                **{k: float(np.median([r[k] for r in rs])) for k in ("p50_ms", "p90_ms", "p99_ms", "max_ms",
                                                                     "requests_per_s")},
                "server_cpu_us_per_request": float(np.median([r["server_cpu_us_per_request"] for r in rs]))
                if all(r["server_cpu_us_per_request"] is not None for r in rs) else None,
                "errors": int(sum(r["errors"] for r in rs))}

    summary = [median(p, c) for p in ("robot link (TCP)", "HTTP map") for c in (1, args.clients)]
    tcp, http_ = summary[1], summary[3]
    goal = {"p99_ms_at_most": GOAL_P99_MS, "clients": args.clients, "requests_per_client": args.requests,
            "p99_ms": tcp["p99_ms"], "errors": tcp["errors"],
            "met": bool(tcp["p99_ms"] <= GOAL_P99_MS and tcp["errors"] == 0)}
    ratio = {"p50_http_over_tcp": http_["p50_ms"] / tcp["p50_ms"], "p99_http_over_tcp": http_["p99_ms"] / tcp["p99_ms"],
             "throughput_tcp_over_http": tcp["requests_per_s"] / http_["requests_per_s"]}
    command = "python -m benchmarks robotlink" + (" -- " + " ".join(argv) if argv else "")
    result = {"benchmark": "robotlink", "command": command,
              "machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "platform": platform.platform(),
                          "loadavg_1min_before": load_before[0], "loadavg_1min_after": load_after[0]},
              "runs": rows, "summary": summary, "ratio": ratio, "goal": goal}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "robotlink.json").write_text(json.dumps(result, indent=2) + "\n")
    lines = [
        "# Robot link load test", "",
        f"`{command}` on {platform.platform()} ({os.cpu_count()} CPUs, shared), Python {platform.python_version()}. "
        "Server: `eyetohand serve --robot-port` (one process: uvicorn and the robot link in one event loop) on "
        f"127.0.0.1, calibration: Table 1, model `paper`. Clients: one asyncio event loop in one process, one connection each, "
        f"{args.requests} one-point requests per client back to back (send, read the reply, next), every reply "
        "checked against `Calibration.map` and `Calibration.inside`. Latency measured by the client, request "
        f"written to reply read (replies are checked after each client's timed loop). Each scenario run {args.repeats} times, interleaved; medians below. Machine load "
        f"(1-min average) {load_before[0]:.2f} before, {load_after[0]:.2f} after: other processes share the 2 CPUs, "
        "and the tail latency follows that load. Server CPU per request: the server process's user + system CPU "
        "time (`/proc/PID/stat`) over the scenario, divided by its requests; it depends much less on the load than "
        "the latencies do.", "",
        "| protocol | clients | requests per run | req/s | p50 ms | p90 ms | p99 ms | max ms | server CPU µs per request | errors (all runs) |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for s in summary:
        lines.append(f"| {s['protocol']} | {s['clients']} | {s['requests_per_run']} | {s['requests_per_s']:.0f} | "
                     f"{s['p50_ms']:.3f} | {s['p90_ms']:.3f} | {s['p99_ms']:.3f} | {s['max_ms']:.1f} | "
                     f"{'-' if s['server_cpu_us_per_request'] is None else format(s['server_cpu_us_per_request'], '.0f')} | "
                     f"{s['errors']} |")
    lines += ["", f"With {args.clients} clients the robot link answers {ratio['throughput_tcp_over_http']:.1f} times "
              f"as many requests per second as the HTTP map, at {1 / ratio['p50_http_over_tcp']:.2f} times its p50 "
              f"and {1 / ratio['p99_http_over_tcp']:.2f} times its p99.", "",
              f"Goal: {args.clients} clients x {args.requests} MAP requests, no error, p99 <= {GOAL_P99_MS:g} ms: "
              f"**{'met' if goal['met'] else 'not met'}** (p99 {tcp['p99_ms']:.3f} ms, {tcp['errors']} errors).", ""]
    (out / "robotlink.md").write_text("\n".join(lines))
    print(f"wrote {out / 'robotlink.md'} and robotlink.json")
    return 0 if all(r["errors"] == 0 for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
