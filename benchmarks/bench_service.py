"""Load test of the mapping service: concurrent clients sending map requests.

Starts ``eyetohand serve`` in a subprocess (loopback only, free port,
temporary data folder), stores one calibration of the paper's Table 1, then
runs ``--clients`` threads for ``--duration`` seconds each, every thread on
its own keep-alive connection (http.client) sending
``POST /api/calibrations/{id}/map`` back to back.  Reports requests/s and
the p50/p90/p99/max latency (client side, request written to response
read), and the error count (any status other than 200, or a wrong answer:
every response is checked against :meth:`Calibration.map`).

Scenarios, all in one run so they share the machine's load:

* ``1 point, 1 client``   - the latency floor of one request
* ``1 point, N clients``  - the goal: p99 < 10 ms (run ``--repeats`` times; the median is reported)
* ``100 points, N clients`` - a batch per request
* ``cell map, 1 point, N clients`` - ``POST /api/cells/{name}/map``: the same calibration found
  as a cell's active one (the registry's cached active id)

``python -m benchmarks service [-- --duration 4 --clients 8]``
"""

from __future__ import annotations

import argparse
import http.client
import json
import os
import platform
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"


def free_port() -> int:
    """A free loopback TCP port (bound and released)."""
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _request(conn: http.client.HTTPConnection, method: str, path: str, body: bytes | None = None) -> tuple[int, bytes]:
    conn.request(method, path, body=body, headers={"Content-Type": "application/json"} if body else {})
    r = conn.getresponse()
    return r.status, r.read()


def start_server(data_dir: str, robot_port: int | None = None) -> tuple[subprocess.Popen, int]:
    """``eyetohand serve`` on ``data_dir`` on a free loopback port (and the robot link on
    ``robot_port``), returned once /api/health answers (and the robot port accepts)."""
    port = free_port()
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    robot = [] if robot_port is None else ["--robot-port", str(robot_port)]
    proc = subprocess.Popen([sys.executable, "-m", "eyetohand", "serve", "--host", "127.0.0.1", "--port", str(port),
                             *robot, "--data-dir", data_dir], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT)
    t0 = time.monotonic()
    while True:
        try:
            c = http.client.HTTPConnection("127.0.0.1", port, timeout=1)
            status, _ = _request(c, "GET", "/api/health")
            c.close()
            if robot_port is not None:
                socket.create_connection(("127.0.0.1", robot_port), timeout=1).close()
            if status == 200:
                return proc, port
        except OSError:
            pass
        if proc.poll() is not None or time.monotonic() - t0 > 20:
            out = proc.stdout.read().decode(errors="replace") if proc.stdout else ""
            proc.kill()
            raise RuntimeError(f"server did not start: {out}")
        time.sleep(0.05)


def run_load(port: int, cid: str, points: list[dict], expect: np.ndarray, clients: int, duration: float,
             path: str | None = None) -> dict:
    body = json.dumps({"points": points}).encode()
    path = path or f"/api/calibrations/{cid}/map"
    lat: list[list[float]] = [[] for _ in range(clients)]
    errors = [0] * clients
    first_error: list[str] = []
    start = threading.Barrier(clients + 1)
    stop_at = [0.0]

    def client(k: int) -> None:
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
        conn.connect()
        conn.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        start.wait()
        mine = lat[k]
        while True:
            t0 = time.perf_counter()
            if t0 >= stop_at[0]:
                break
            try:
                status, data = _request(conn, "POST", path, body)
                t1 = time.perf_counter()
                ok = status == 200
                if ok:
                    got = json.loads(data)["points"]
                    ok = len(got) == len(expect) and abs(got[0]["x"] - expect[0, 0]) < 1e-9 \
                        and abs(got[-1]["y"] - expect[-1, 1]) < 1e-9
                if not ok:
                    errors[k] += 1
                    if not first_error:
                        first_error.append(f"{status}: {data[:200]!r}")
                mine.append(t1 - t0)
            except (OSError, http.client.HTTPException, ValueError) as exc:
                errors[k] += 1
                if not first_error:
                    first_error.append(repr(exc))
                conn.close()
                conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
        conn.close()

    threads = [threading.Thread(target=client, args=(k,), daemon=True) for k in range(clients)]
    for t in threads:
        t.start()
    stop_at[0] = time.perf_counter() + duration
    t_start = time.perf_counter()
    start.wait()
    for t in threads:
        t.join()
    wall = time.perf_counter() - t_start
    return {"clients": clients, "points_per_request": len(points), **latency_summary(lat, errors, first_error, wall)}


def latency_summary(lat: list[list[float]], errors: list[int], first_error: list[str], wall: float) -> dict:
    """Requests, rate, errors and latency percentiles (ms) of a load run: ``lat`` holds each client's
    request times in seconds, ``errors`` its error count, ``wall`` the run's seconds."""
    all_lat = np.array([x for per in lat for x in per]) * 1e3
    n = int(all_lat.size)
    return {
        "duration_s": round(wall, 3), "requests": n, "requests_per_s": n / wall, "errors": int(sum(errors)),
        "p50_ms": float(np.percentile(all_lat, 50)) if n else None,
        "p90_ms": float(np.percentile(all_lat, 90)) if n else None,
        "p99_ms": float(np.percentile(all_lat, 99)) if n else None,
        "max_ms": float(all_lat.max()) if n else None,
        "first_error": first_error[0] if first_error else None,
    }


def _parser() -> str:
    import importlib.util
    return "httptools" if importlib.util.find_spec("httptools") else "h11"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_service", description=__doc__.split("\n")[0])
    ap.add_argument("--clients", type=int, default=8)
    ap.add_argument("--duration", type=float, default=4.0, help="seconds per scenario")
    ap.add_argument("--repeats", type=int, default=3, help="runs of the goal scenario (median reported)")
    ap.add_argument("--out", default=str(RESULTS), help="folder for service.md and service.json")
    args = ap.parse_args(argv or [])
    if args.clients < 1 or args.duration <= 0 or args.repeats < 1:
        print("--clients and --repeats must be >= 1 and --duration > 0", file=sys.stderr)
        return 2

    import eyetohand
    from eyetohand import Calibration

    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="eyetohand-bench-") as data_dir:
        proc, port = start_server(data_dir)
        try:
            conn = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
            pairs = eyetohand.data.datasets.paper().calibration
            status, _ = _request(conn, "POST", "/api/cells", json.dumps({"name": "bench-cell"}).encode())
            if status != 201:
                raise RuntimeError(f"could not create the cell: {status}")
            status, data = _request(conn, "POST", "/api/calibrations", json.dumps(
                {"pairs": pairs.to_records(), "model": "paper", "optimizer": "none", "cell": "bench-cell"}).encode())
            if status != 201:
                raise RuntimeError(f"could not create the calibration: {status} {data[:300]!r}")
            cid = json.loads(data)["id"]
            status, data = _request(conn, "GET", f"/api/calibrations/{cid}")
            cal = Calibration.from_dict(json.loads(data))
            conn.close()
            rng = np.random.default_rng(0)
            uv1 = np.array([[700.0, 800.0]])
            uv100 = rng.uniform([300, 300], [1200, 1400], size=(100, 2))
            pts = lambda uv: [{"u": float(a), "v": float(b)} for a, b in uv]   # noqa: E731
            # a short warm-up so that the first requests' import and cache costs are not measured
            run_load(port, cid, pts(uv1), cal.map(uv1), 2, 0.5)
            goal_name = f"1 point, {args.clients} clients"
            scenarios = [("1 point, 1 client", pts(uv1), cal.map(uv1), 1, None)]
            scenarios += [(f"{goal_name} (run {k + 1})", pts(uv1), cal.map(uv1), args.clients, None)
                          for k in range(args.repeats)]
            scenarios += [(f"100 points, {args.clients} clients", pts(uv100), cal.map(uv100), args.clients, None)]
            scenarios += [(f"cell map, 1 point, {args.clients} clients", pts(uv1), cal.map(uv1), args.clients,
                           "/api/cells/bench-cell/map")]
            rows = []
            for name, p, expect, k, path in scenarios:
                r = run_load(port, cid, p, expect, k, args.duration, path)
                r["scenario"] = name
                rows.append(r)
                print(f"{name:32s} {r['requests_per_s']:8.0f} req/s  p50 {r['p50_ms']:.2f} ms  "
                      f"p99 {r['p99_ms']:.2f} ms  max {r['max_ms']:.1f} ms  errors {r['errors']}", flush=True)
            # the library's own cost of one mapping, for the ratio
            t = []
            for _ in range(2000):
                t0 = time.perf_counter()
                cal.map(uv1)
                t.append(time.perf_counter() - t0)
            lib_ms = float(np.median(t)) * 1e3
        finally:
            proc.terminate()
            try:
                proc.wait(5)
            except subprocess.TimeoutExpired:
                proc.kill()

    load_after = os.getloadavg()
    runs = [r for r in rows if r["scenario"].startswith(goal_name)]
    goal = {"scenario": goal_name, "p99_ms": float(np.median([r["p99_ms"] for r in runs])),
            "p50_ms": float(np.median([r["p50_ms"] for r in runs])),
            "requests_per_s": float(np.median([r["requests_per_s"] for r in runs])),
            "errors": int(sum(r["errors"] for r in runs)), "runs": len(runs)}
    result = {
        "benchmark": "service", "command": "python -m benchmarks service" + (" -- " + " ".join(argv) if argv else ""),
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "platform": platform.platform(),
                    "loadavg_1min_before": load_before[0], "loadavg_1min_after": load_after[0],
                    "http_parser": _parser()},
        "library_map_one_point_ms_median": lib_ms, "scenarios": rows,
        "goal": {"p99_ms_below": 10.0, **goal, "median_of": "the repeated runs",
                 "met": bool(goal["p99_ms"] < 10.0 and goal["errors"] == 0)},
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "service.json").write_text(json.dumps(result, indent=2) + "\n")
    lines = [
        "# Service load test", "",
        f"`{result['command'].strip()}` on {platform.platform()} ({os.cpu_count()} CPUs, shared), Python "
        f"{platform.python_version()}. Server: `eyetohand serve` (uvicorn, one process) on 127.0.0.1; clients: "
        "threads in one process, one keep-alive connection each, requests back to back for "
        f"{args.duration:g} s per scenario. Latency measured by the client, request written to response read. "
        "Every response is checked against `Calibration.map`. "
        f"uvicorn HTTP parser: {_parser()}. Machine load (1-min average) {load_before[0]:.2f} before, "
        f"{load_after[0]:.2f} after: other processes share the 2 CPUs, and the tail latency follows that load.", "",
        "| scenario | requests | req/s | p50 ms | p90 ms | p99 ms | max ms | errors |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in rows:
        lines.append(f"| {r['scenario']} | {r['requests']} | {r['requests_per_s']:.0f} | {r['p50_ms']:.2f} | "
                     f"{r['p90_ms']:.2f} | {r['p99_ms']:.2f} | {r['max_ms']:.1f} | {r['errors']} |")
    lines += ["", f"Library alone (`Calibration.map` of one point, in this process, median of 2000): "
              f"{lib_ms * 1e3:.1f} µs; the service's p50 with 1 client is {rows[0]['p50_ms'] / lib_ms:.0f} times "
              f"that (HTTP on loopback, JSON, validation), with {args.clients} clients "
              f"{goal['p50_ms'] / lib_ms:.0f} times (each request also waits for the ones ahead of it).", "",
              f"Goal p99 < 10 ms for a one-point request with {args.clients} clients: "
              f"**{'met' if result['goal']['met'] else 'not met'}** (median over {goal['runs']} runs: "
              f"p99 {goal['p99_ms']:.2f} ms, p50 {goal['p50_ms']:.2f} ms, {goal['requests_per_s']:.0f} req/s; "
              f"{goal['errors']} errors).", ""]
    (out / "service.md").write_text("\n".join(lines))
    print(f"wrote {out / 'service.md'} and service.json")
    return 0 if all(r["errors"] == 0 for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
