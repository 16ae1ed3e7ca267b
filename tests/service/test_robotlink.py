"""The robot link (``eyetohand serve --robot-port``): the line protocol over real loopback sockets.

Ground truth: the library itself (:meth:`Calibration.map`, :meth:`Calibration.inside`) on the
same calibration, and, for the rotation calibration, the simulated cell's true commanded
positions.  Replies are fixed point with 1 nm resolution in the calibration's units, so a
reply number must be within 0.5 nm (+ float rounding) of the library's.  The link runs
in-process on its own event loop thread (port 0: a free port); the last tests run
``eyetohand serve`` itself as a subprocess.
"""

from __future__ import annotations

import asyncio
import http.client
import json
import os
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from conftest import free_port
from linkclient import Client, Running

import eyetohand as eh
from eyetohand.cli import main as cli_main
from eyetohand.core.errors import CalibrationFileError
from eyetohand.fitting.rotation import angle_refusal, rot
from eyetohand.core.formatting import csv_decimals as decimals
from eyetohand.service.robotlink import RobotLink
from eyetohand.simulate import CELLS

TOKEN = "robot-link-token-0123456789"


# --------------------------------------------------------------------------- calibrations and a running link
@pytest.fixture(scope="module")
def cals():
    paper = eh.calibrate(eh.datasets.paper().calibration, model="paper", optimizer="none")
    cell = CELLS["paper-like"]()
    pairs, _ = cell.rotation_pairs(offset=(20.0, -7.0), arc=90.0, n_poses=5, seed=1)
    rotation = eh.calibrate(pairs)
    mcell = CELLS["metres"]()
    mpairs, _ = mcell.rotation_pairs(offset=(0.02, 0.005), arc=60.0, n_poses=4, seed=1)
    metres = eh.calibrate(mpairs)
    one, _ = cell.rotation_pairs(offset=(20.0, 0.0), rz_ref=30.0, n_poses=0, seed=1)
    one_angle = eh.calibrate(one)
    two_cell = CELLS["two-heights"]()
    two = eh.calibrate(two_cell.calibration_pairs(seed=1)[0])
    assert two.model.multi_height
    assert rotation.tool_offset is not None and metres.units == "m" and one_angle.tool_angle == 30.0
    hom = eh.calibrate(eh.datasets.paper().calibration, model="homography")
    return {"line-3-pick": paper, "rot": rotation, "metres": metres, "one-angle": one_angle, "two": two, "hom": hom,
            "_cells": {"rot": cell, "metres": mcell, "two": two_cell}}


def resolver(cals):
    def resolve(key: str):
        if key.startswith("_"):
            raise KeyError(key)
        if key == "damaged":
            raise CalibrationFileError("damaged.json: the parameters do not reproduce the stored rms")
        if key == "retired-cell":
            raise LookupError("cell 'retired-cell' has no active calibration")
        if key == "unreadable":
            raise PermissionError(13, "Permission denied")
        if key == "bug":
            raise ZeroDivisionError("a bug in the resolver")
        return cals[key]
    return resolve


@pytest.fixture()
def link(cals):
    run = Running(RobotLink(resolver(cals), fast=lambda key: True))
    yield run
    run.stop()


def parse_ok(reply: str) -> tuple[np.ndarray, bool]:
    head, *rest = reply.split(" ")
    assert head == "OK" and len(rest) == 4, reply
    assert rest[3] in ("0", "1")
    return np.array([float(t) for t in rest[:3]]), rest[3] == "1"


def check_reply(reply: str, cal, uv, rz=None, z=None) -> None:
    xyz, inside = parse_ok(reply)
    want = cal.map(np.asarray(uv, float), z, rz=rz)
    tol = 0.5 * 10.0 ** -decimals(cal.units) * (1 + 1e-9) + 1e-12 * np.abs(want).max()
    assert np.all(np.abs(xyz - want) <= tol), (reply, want)
    assert inside == bool(cal.inside(np.array([uv], float))[0])


# --------------------------------------------------------------------------- the protocol
def test_map_equals_the_library(link, cals):
    cal = cals["line-3-pick"]
    c = link.connect()
    rng = np.random.default_rng(5)
    pixels = [(700.0, 800.0), (512.5, 1024.0), (50.0, 50.0), (-300.0, 4000.0)] + \
        [tuple(p) for p in rng.uniform([0, 0], [1600, 1600], size=(20, 2))]
    flags = set()
    for u, v in pixels:
        reply = c.ask(f"MAP line-3-pick {float(u)!r} {float(v)!r}")
        check_reply(reply, cal, (u, v))
        flags.add(reply[-1])
    assert flags == {"0", "1"}                  # pixels inside and outside the calibrated area
    # integers, signs, exponents and spare blanks are numbers too
    assert c.ask("MAP line-3-pick +7e2  800") == c.ask("map\tline-3-pick 700.000 8.0E2")
    c.close()


def test_decimals_give_one_nanometre():
    assert [decimals(u) for u in ("mm", "cm", "m", "um", "in")] == [6, 7, 9, 3, 8]


@pytest.mark.parametrize("key", ["rot", "metres"])
def test_rotation_calibration_with_tool_offset(link, cals, key):
    cal, cell = cals[key], cals["_cells"][key]
    chk = cell.check_pairs(15, seed=4)
    rz = np.random.default_rng(4).uniform(-180, 180, len(chk))
    c = link.connect()
    got = []
    for (u, v), a in zip(chk.uv, rz):
        reply = c.ask(f"MAP {key} {float(u)!r} {float(v)!r} {float(a)!r}")
        check_reply(reply, cal, (u, v), rz=a)
        got.append(parse_ok(reply)[0])
        # without rz: the position to command at the reference angle, as the library says
        check_reply(c.ask(f"MAP {key} {float(u)!r} {float(v)!r}"), cal, (u, v))
    # and against the simulated truth: the position to command so that the target lands on the pixel
    offset = cal.tool_offset.offset
    truth = chk.xyz[:, :2] - np.einsum("nij,j->ni", rot(rz), np.asarray(offset))
    err = np.linalg.norm(np.array(got)[:, :2] - truth, axis=1)
    scale = 1.0 if cal.units == "mm" else 1e-3
    assert err.max() < 0.12 * scale, err.max()
    # metres: 9 decimals
    assert len(c.ask(f"MAP {key} 700 800").split()[1].split(".")[1]) == decimals(cal.units)
    c.close()


def test_mapz_maps_at_a_given_height(link, cals):
    cal, cell = cals["two"], cals["_cells"]["two"]
    parts = [cell.check_pairs(4, z=h, seed=6 + k) for k, h in enumerate((0.0, 40.0, 80.0))]
    uvs = np.vstack([p.uv for p in parts])
    xyzs = np.vstack([p.xyz for p in parts])
    c = link.connect()
    with pytest.raises(eh.MappingError) as exc:
        cal.map(uvs[:1])
    assert c.ask(f"MAP two {float(uvs[0, 0])!r} {float(uvs[0, 1])!r}") == \
        f"ERR {' '.join(str(exc.value).split())}"                  # several heights: z is needed
    for (u, v), z, truth in zip(uvs, xyzs[:, 2], xyzs):
        reply = c.ask(f"MAPZ two {float(u)!r} {float(v)!r} {float(z)!r}")
        check_reply(reply, cal, (u, v), z=z)
        assert np.linalg.norm(parse_ok(reply)[0] - truth) < 0.1    # and near the simulated truth (mm)
        t = c.ask(f"MAPZT two {float(u)!r} {float(v)!r} {float(z)!r}")
        assert t.startswith("(1,") and np.allclose([float(x) for x in t[1:-1].split(",")][1:4],
                                                    parse_ok(reply)[0], rtol=0, atol=0)
        # its pairs have no rz: no tool angle is known, so even rz 0 is refused (the connection stays)
        assert c.ask(f"MAPZT two {float(u)!r} {float(v)!r} {float(z)!r} 0") == "(-3,0,0,0,0)"
        assert c.ask(f"MAPZ two {float(u)!r} {float(v)!r} {float(z)!r} 0") == f"ERR {angle_refusal(0.0, None)}"
    # the working-height calibration at its own height, and the field count
    z0 = float(cals["line-3-pick"].map([700.0, 800.0])[2])
    assert c.ask(f"MAPZ line-3-pick 700 800 {z0!r}") == c.ask("MAP line-3-pick 700 800")
    assert c.ask("MAPZ two 700 800") == "ERR MAPZ takes <cell-or-calibration-id> <u> <v> <z> [<rz>]; got 3 fields"
    assert c.ask("MAPZ two 700 800 nan") == "ERR z is not a number ('nan'); every value must be a finite number"
    c.close()


def test_single_angle_calibration_refuses_another_angle(link, cals):
    c = link.connect()
    check_reply(c.ask("MAP one-angle 700 800 30"), cals["one-angle"], (700.0, 800.0), rz=30.0)
    with pytest.raises(eh.MappingError) as exc:
        cals["one-angle"].map([700.0, 800.0], rz=75.0)
    assert c.ask("MAP one-angle 700 800 75") == f"ERR {' '.join(str(exc.value).split())}"
    assert c.ask("MAPT one-angle 700 800 75") == "(-3,0,0,0,0)"
    assert c.ask("PING") == "PONG"
    c.close()


def test_mapt_reply_is_a_bracketed_list(link, cals):
    c = link.connect()
    plain = parse_ok(c.ask("MAP rot 700 800 45"))
    t = c.ask("MAPT rot 700 800 45")
    assert t.startswith("(") and t.endswith(")") and " " not in t
    vals = [float(x) for x in t[1:-1].split(",")]
    assert vals[0] == 1 and np.array_equal(vals[1:4], plain[0]) and vals[4] == float(plain[1])
    assert c.ask("MAPT nope 1 2") == "(-2,0,0,0,0)"
    assert c.ask("MAPT rot x 2") == "(-1,0,0,0,0)"
    assert c.ask("MAPT rot 1") == "(-1,0,0,0,0)"
    assert c.ask("MAPT damaged 1 2") == "(-3,0,0,0,0)"
    c.close()


def test_ping_and_quit(link):
    c = link.connect()
    assert c.ask("PING") == "PONG"
    assert c.ask("ping") == "PONG"
    assert c.ask("AUTH anything") == "OK"       # no token configured: AUTH is accepted and not needed
    assert c.ask("QUIT") == "OK"
    assert c.closed_by_server()
    c.close()


@pytest.mark.parametrize("line,message", [
    ("FOO 1 2", "ERR unknown command 'FOO'; send MAP, MAPT, MAPZ, MAPZT, PING, AUTH or QUIT"),
    ("", "ERR empty line; send MAP, MAPT, MAPZ, MAPZT, PING, AUTH or QUIT"),
    ("   \t ", "ERR empty line; send MAP, MAPT, MAPZ, MAPZT, PING, AUTH or QUIT"),
    ("MAP", "ERR MAP takes <cell-or-calibration-id> <u> <v> [<rz>]; got 0 fields"),
    ("MAP line-3-pick 700", "ERR MAP takes <cell-or-calibration-id> <u> <v> [<rz>]; got 2 fields"),
    ("MAP line-3-pick 700 800 0 1", "ERR MAP takes <cell-or-calibration-id> <u> <v> [<rz>]; got 5 fields"),
    ("MAP line-3-pick abc 800", "ERR u is not a number ('abc'); every value must be a finite number"),
    ("MAP line-3-pick 700 nan", "ERR v is not a number ('nan'); every value must be a finite number"),
    ("MAP line-3-pick inf 800", "ERR u is not a number ('inf'); every value must be a finite number"),
    ("MAP line-3-pick 1e999 800", "ERR u is not finite ('1e999'); every value must be a finite number"),
    ("MAP line-3-pick 700 800 -Infinity", "ERR rz is not a number ('-Infinity'); every value must be a finite number"),
    ("MAP line-3-pick 7_00 800", "ERR u is not a number ('7_00'); every value must be a finite number"),
    ("MAP line-3-pick 0x10 800", "ERR u is not a number ('0x10'); every value must be a finite number"),
    ("MAP line-3-pick 700,5 800", "ERR u is not a number ('700,5'); every value must be a finite number"),
    ("MAP no-such-cell 700 800", "ERR unknown cell or calibration 'no-such-cell'"),
    ("MAP _cells 700 800", "ERR unknown cell or calibration '_cells'"),
    ("MAP damaged 700 800", "ERR damaged.json: the parameters do not reproduce the stored rms"),
    ("MAP retired-cell 700 800", "ERR cell 'retired-cell' has no active calibration"),
    ("MAP unreadable 700 800", "ERR the calibration store cannot be used (Permission denied)"),
    ("MAP bug 700 800", "ERR internal error (ZeroDivisionError)"),
    ("PING now", "ERR PING takes no fields"),
    ("MAP line-3-pick 700 8\x0000", "ERR v is not a number ('8\\x0000'); every value must be a finite number"),
])
def test_bad_lines_get_err_and_the_connection_stays_usable(link, cals, line, message):
    c = link.connect()
    assert c.ask(line) == message
    assert c.ask("PING") == "PONG"
    check_reply(c.ask("MAP line-3-pick 700 800"), cals["line-3-pick"], (700.0, 800.0))
    c.close()


def test_non_ascii_and_crlf(link, cals):
    c = link.connect()
    c.send("MAP line-3-pick 700 800 \u00b0\n".encode("utf-8"))
    assert c.reply() == "ERR the line is not ASCII text"
    c.send(b"MAP line-3-pick 700 800\r\nPING\r\n")
    check_reply(c.reply(), cals["line-3-pick"], (700.0, 800.0))
    assert c.reply() == "PONG"
    c.close()


def test_long_lines(link, cals):
    c = link.connect()
    # exactly 1024 bytes (padded with blanks) plus "\r\n": accepted
    req = "MAP line-3-pick 700 800"
    c.send(req + " " * (1024 - len(req)) + "\r\n")
    check_reply(c.reply(), cals["line-3-pick"], (700.0, 800.0))
    # 1025 bytes: refused, with the line complete in one piece
    c.send("x" * 1025 + "\n")
    assert c.reply() == "ERR line longer than 1024 bytes"
    assert c.ask("PING") == "PONG"
    # 200 KiB in pieces, no newline for a while: refused once, the rest discarded up to its end
    for _ in range(50):
        c.send(b"MAP " * 1024)
    c.send(b"tail\nPING\n")
    assert c.reply() == "ERR line longer than 1024 bytes"
    assert c.reply() == "PONG"
    check_reply(c.ask("MAP line-3-pick 1 2"), cals["line-3-pick"], (1.0, 2.0))
    c.close()


@pytest.mark.slow
def test_many_requests_on_one_connection(link, cals):
    cal = cals["rot"]
    uv = np.random.default_rng(11).uniform([0, 0], [1280, 1024], size=(2000, 2))
    rz = np.random.default_rng(12).uniform(-180, 180, len(uv))
    c = link.connect()
    for (u, v), a in zip(uv, rz):
        check_reply(c.ask(f"MAP rot {float(u)!r} {float(v)!r} {float(a)!r}"), cal, (u, v), rz=a)
    c.close()


def test_pipelined_requests_are_answered_in_order(link, cals):
    cal = cals["line-3-pick"]
    uv = np.random.default_rng(13).uniform([0, 0], [1600, 1600], size=(500, 2))
    lines, expect = [], []
    for i, (u, v) in enumerate(uv):
        lines.append(f"MAP line-3-pick {float(u)!r} {float(v)!r}")
        expect.append((u, v))
        if i % 50 == 7:                          # errors in between keep their place
            lines += ["PING", "MAP nope 1 2"]
            expect += ["PONG", "ERR unknown cell or calibration 'nope'"]
    c = link.connect()
    c.send("".join(line + "\n" for line in lines))    # all at once, before reading any reply
    for want in expect:
        reply = c.reply()
        if isinstance(want, str):
            assert reply == want
        else:
            check_reply(reply, cal, want)
    c.close()


def test_idle_connections_time_out(cals):
    run = Running(RobotLink(resolver(cals), fast=lambda key: True, idle=0.3))
    try:
        c = run.connect()
        assert c.ask("PING") == "PONG"
        assert c.reply() == "ERR no request for 0.3 s; closing the connection"
        assert c.closed_by_server()
        c.close()
        # a partial line does not count as a request
        c = run.connect()
        c.send("PI")
        assert c.reply() == "ERR no request for 0.3 s; closing the connection"
        assert c.closed_by_server()
        c.close()
        assert run.wait_connections(0) == 0
    finally:
        run.stop()


def test_connection_limit(cals):
    run = Running(RobotLink(resolver(cals), fast=lambda key: True, max_connections=2))
    try:
        a, b = run.connect(), run.connect()
        assert a.ask("PING") == "PONG" and b.ask("PING") == "PONG"
        c = run.connect()
        assert c.reply() == "ERR the robot link is at its limit of 2 connections; try again later"
        assert c.closed_by_server()
        c.close()
        a.close()
        assert run.wait_connections(1) == 1
        d = run.connect()
        assert d.ask("PING") == "PONG"
        b.close()
        d.close()
    finally:
        run.stop()


def test_client_disconnect_mid_line(link, cals):
    c = link.connect()
    assert c.ask("PING") == "PONG"
    c.send("MAP line-3-pick 700 8")             # and gone
    c.close()
    d = link.connect()
    d.send("MAP line-3-pick 70")
    d.sock.shutdown(socket.SHUT_WR)             # half-closed mid-line: nothing to answer
    assert d.closed_by_server()
    d.close()
    assert link.wait_connections(0) == 0
    e = link.connect()
    check_reply(e.ask("MAP line-3-pick 700 800"), cals["line-3-pick"], (700.0, 800.0))
    e.close()


def test_a_slow_resolve_does_not_hold_up_other_connections(cals):
    release = threading.Event()
    entered = threading.Event()
    base = resolver(cals)

    def resolve(key):
        if key == "slow":
            entered.set()
            release.wait(30)
            return cals["line-3-pick"]
        return base(key)

    run = Running(RobotLink(resolve, fast=lambda key: key != "slow"))
    try:
        slow, other = run.connect(), run.connect()
        slow.send("MAP slow 700 800\n")
        assert entered.wait(10)
        # while "slow" is still being resolved, the other connection is answered
        check_reply(other.ask("MAP line-3-pick 700 800"), cals["line-3-pick"], (700.0, 800.0))
        assert other.ask("PING") == "PONG"
        release.set()
        check_reply(slow.reply(), cals["line-3-pick"], (700.0, 800.0))
        slow.close()
        other.close()
    finally:
        release.set()
        run.stop()


def test_no_tool_angle_known_refuses_any_rz_and_the_connection_stays(link, cals):
    """The paper pairs have no rz: ``MAP key 700 800 30`` answered the reference angle's position;
    now ERR with the library's one sentence, and the connection goes on."""
    c = link.connect()
    for key in ("line-3-pick", "hom"):
        for a in (30.0, 0.0):
            assert c.ask(f"MAP {key} 700 800 {a:g}") == f"ERR {angle_refusal(a, None)}"
            assert c.ask(f"MAPT {key} 700 800 {a:g}") == "(-3,0,0,0,0)"
            assert c.ask("PING") == "PONG"
        check_reply(c.ask(f"MAP {key} 700 800"), cals[key], (700.0, 800.0))
    c.close()


def test_a_pixel_beyond_the_horizon_is_refused(link, cals):
    """Through a homography a pixel far out on the near side of its horizon maps (to a finite
    point, outside the calibrated area); one beyond it is refused with the library's sentence."""
    cal = cals["hom"]
    with pytest.raises(eh.MappingError) as exc:
        cal.map([-1e6, 800.0])
    c = link.connect()
    assert c.ask("MAP hom -1e6 800") == f"ERR {exc.value.reason}"
    assert exc.value.reason == ("pixel (-1e+06, 800) is beyond the horizon of the homography (the robot plane's "
                                "vanishing line, where the map's projective denominator changes sign): what it "
                                "sees is not a point of the robot plane in front of the camera; it cannot be mapped")
    assert c.ask("MAPT hom -1e6 800") == "(-3,0,0,0,0)"
    xyz, inside = parse_ok(c.ask("MAP hom 1e150 800"))              # the near side, far out: a point
    # (the numbers docs/robot-link.md shows, to a tolerance: an iterative fit's last digits vary)
    assert not inside and np.allclose(xyz, [-30744.499661, -21148.164355, 167.4166], rtol=1e-7)
    line = cal.model.matrix()[2]
    assert -(line[1] * 800.0 + line[2]) / line[0] == pytest.approx(-487271, abs=1.0)   # its horizon at v = 800
    check_reply(c.ask("MAP hom -1e5 800"), cal, (-1e5, 800.0))
    assert c.ask("PING") == "PONG"
    c.close()


def test_requests_mapped_together_give_each_its_own_answer(link, cals):
    """Requests ready in the same turn of the event loop are mapped in one call per calibration
    (RobotLink.submit): each gets the answer it would get alone, and one refused request (an angle
    a single-angle calibration does not hold) does not fail the others."""
    rng = np.random.default_rng(21)
    uv = rng.uniform([0, 0], [1280, 1024], size=(12, 2))
    rz = rng.uniform(-180, 180, 12)
    jobs = []
    for i, (u, v) in enumerate(uv):
        key = ("line-3-pick", "rot", "metres", "one-angle")[i % 4]
        a = None if i % 3 == 0 else float(rz[i])
        if key == "one-angle":
            a = 30.0 if i % 8 == 3 else 75.0
        jobs.append((key, float(u), float(v), a, None))
    jobs += [("two", float(u), float(v), None, z) for (u, v), z in zip(uv[:3], (0.0, 40.0, 80.0))]

    async def together():
        futs = [link.link.submit(cals[k], u, v, a, z) for k, u, v, a, z in jobs]     # all before the flush
        return await asyncio.gather(*futs, return_exceptions=True)

    got = asyncio.run_coroutine_threadsafe(together(), link.loop).result(10)
    refused = 0
    for (k, u, v, a, z), r in zip(jobs, got):
        cal = cals[k]
        if (k == "one-angle" and a == 75.0) or (k == "line-3-pick" and a is not None):
            # an angle the one-angle calibration does not hold; any angle for one with no rz (the paper's)
            angles = [30.0] if k == "one-angle" else None
            assert isinstance(r, eh.MappingError) and str(r) == angle_refusal(a, angles), (k, a, r)
            refused += 1
            continue
        want = cal.map([u, v], z, rz=a)
        assert np.array_equal(r[:3], want), (k, r, want)           # the same floats as one by one
        assert r[3] == bool(cal.inside(np.array([[u, v]]))[0])
    assert refused >= 1


@pytest.mark.slow
def test_concurrent_clients_on_several_calibrations(link, cals):
    keys = ["line-3-pick", "rot", "metres", "rot"]
    failures = []

    def client(k):
        rng = np.random.default_rng(100 + k)
        c = link.connect()
        try:
            for u, v, a in zip(rng.uniform(0, 1280, 300), rng.uniform(0, 1024, 300), rng.uniform(-90, 90, 300)):
                key = keys[k % 4] if k < 4 else ("rot", "metres")[k % 2]    # with rz: the tool-offset ones
                line = f"MAP {key} {float(u)!r} {float(v)!r}" + ("" if k < 4 else f" {float(a)!r}")
                check_reply(c.ask(line), cals[key], (u, v), rz=None if k < 4 else a)
        except AssertionError as exc:
            failures.append(exc)
        finally:
            c.close()

    threads = [threading.Thread(target=client, args=(k,)) for k in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert not failures, failures[0]


# --------------------------------------------------------------------------- the token
def test_auth_required_when_a_token_is_set(cals):
    run = Running(RobotLink(resolver(cals), fast=lambda key: True, token=TOKEN))
    try:
        c = run.connect()
        assert c.ask("PING") == "ERR send AUTH <token> first"
        assert c.ask("MAP line-3-pick 700 800") == "ERR send AUTH <token> first"
        assert c.ask("MAPT line-3-pick 700 800") == "(-4,0,0,0,0)"
        assert c.ask("AUTH " + TOKEN[:-1] + "X") == "ERR wrong token; closing the connection"
        assert c.closed_by_server()
        c.close()
        c = run.connect()
        assert c.ask("AUTH") == "ERR AUTH takes one field, the token"
        assert c.closed_by_server()
        c.close()
        c = run.connect()
        assert c.ask("AUTH " + TOKEN) == "OK"
        assert c.ask("PING") == "PONG"
        check_reply(c.ask("MAP line-3-pick 700 800"), cals["line-3-pick"], (700.0, 800.0))
        c.close()
    finally:
        run.stop()


def test_unauthenticated_connections_are_closed_after_the_auth_window(cals):
    run = Running(RobotLink(resolver(cals), fast=lambda key: True, token=TOKEN, auth_window=0.3))
    try:
        c = run.connect()
        assert c.ask("PING") == "ERR send AUTH <token> first"      # lines before AUTH do not extend it
        assert c.reply() == "ERR no AUTH within 0.3 s; closing the connection"
        assert c.closed_by_server()
        c.close()
        assert run.wait_connections(0) == 0
    finally:
        run.stop()


# --------------------------------------------------------------------------- eyetohand serve --robot-port


@pytest.mark.parametrize("argv,fragment", [
    (["--robot-port", "0"], "--robot-port must be 1-65535; got 0"),
    (["--robot-port", "70000"], "--robot-port must be 1-65535; got 70000"),
    (["--port", "8123", "--robot-port", "8123"], "--robot-port must differ from --port (8123)"),
    (["--robot-port", "9100", "--robot-idle", "0"], "--robot-idle must be 0.1 to 86400 seconds; got 0"),
    (["--robot-port", "9100", "--robot-idle", "nan"], "--robot-idle must be 0.1 to 86400 seconds; got nan"),
    (["--robot-port", "9100", "--robot-max-connections", "0"], "--robot-max-connections must be at least 1"),
    (["--robot-idle", "5"], "--robot-idle and --robot-max-connections need --robot-port PORT"),
    # a non-loopback bind needs the token, for the robot link as for HTTP (refused before binding)
    (["--host", "0.0.0.0", "--robot-port", "9100"], "--host 0.0.0.0 exposes the service beyond this machine"),
])
def test_serve_options_are_checked(tmp_path, capsys, monkeypatch, argv, fragment):
    monkeypatch.delenv("EYETOHAND_TOKEN", raising=False)
    rc = cli_main(["serve", "--data-dir", str(tmp_path / "d"), *argv])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and fragment in err[0], err


def _start(tmp_path, *extra, env=None):
    port, rport = free_port(), free_port()
    proc = subprocess.Popen([sys.executable, "-m", "eyetohand", "serve", "--port", str(port), "--robot-port",
                             str(rport), "--data-dir", str(tmp_path / "cals"), *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            env={**{k: v for k, v in os.environ.items() if k != "EYETOHAND_TOKEN"}, **(env or {})})
    return proc, port, rport


def _stop(proc) -> str:
    proc.terminate()
    try:
        out, _ = proc.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
    return out.decode(errors="replace")


@pytest.mark.slow
def test_serve_robot_port_answers_as_the_http_map(tmp_path):
    proc, port, rport = _start(tmp_path)
    try:
        banner = proc.stdout.readline().decode()
        assert f"http://127.0.0.1:{port}/, robot link tcp://127.0.0.1:{rport}" in banner, banner
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
        for _ in range(200):
            try:
                conn.request("GET", "/api/health")
                conn.getresponse().read()
                break
            except OSError:
                conn.close()
                time.sleep(0.05)
        pairs = eh.datasets.paper().calibration.to_records()
        conn.request("POST", "/api/calibrations", json.dumps({"pairs": pairs, "model": "paper",
                                                              "optimizer": "none"}),
                     {"Content-Type": "application/json"})
        cid = json.loads(conn.getresponse().read())["id"]
        pts = [{"u": 700.0, "v": 800.0}, {"u": 512.5, "v": 1024.0}, {"u": 50.0, "v": 50.0}]
        conn.request("POST", f"/api/calibrations/{cid}/map", json.dumps({"points": pts}),
                     {"Content-Type": "application/json"})
        want = json.loads(conn.getresponse().read())["points"]
        c = Client(socket.create_connection(("127.0.0.1", rport), timeout=10))
        for p, w in zip(pts, want):
            xyz, inside = parse_ok(c.ask(f"MAP {cid} {p['u']!r} {p['v']!r}"))
            assert np.all(np.abs(xyz - [w["x"], w["y"], w["z"]]) <= 0.5e-6 * (1 + 1e-9))
            assert inside == w["inside"]
        assert c.ask("MAP 20000101-000000-abcdef 1 2") == "ERR no calibration with id '20000101-000000-abcdef'"
        assert c.ask("MAP ../etc/passwd 1 2") == "ERR no cell named '../etc/passwd'"
        assert c.ask("MAP line-3-pick 1 2") == "ERR no calibration with id 'line-3-pick'"   # no such cell either

        # a cell: its name maps with its active calibration, and follows an activation
        def call(method, path, body=None, ctype="application/json"):
            conn.request(method, path, body, {"Content-Type": ctype} if body is not None else {})
            r = conn.getresponse()
            return r.status, r.read()

        assert call("POST", "/api/cells", json.dumps({"name": "line-3-pick"}))[0] == 201
        assert c.ask("MAP line-3-pick 1 2") == (                          # no active calibration yet
            "ERR cell 'line-3-pick' has no active calibration: activate a version (eyetohand registry activate "
            "line-3-pick vN or the page's Activate)")
        status, text = call("GET", f"/api/calibrations/{cid}")
        assert call("POST", "/api/cells/line-3-pick/calibrations?activate=true", text)[0] == 201
        status, data = call("POST", "/api/calibrations", json.dumps({"pairs": pairs, "model": "affine",
                                                                     "optimizer": "none"}))
        other = json.loads(data)["id"]
        status, text2 = call("GET", f"/api/calibrations/{other}")
        status, data = call("POST", "/api/cells/line-3-pick/calibrations?activate=false", text2)
        second = json.loads(data)["id"]
        for expect_id in (cid, second):
            if expect_id == second:
                assert call("POST", "/api/cells/line-3-pick/activate", json.dumps({"id": second}))[0] == 200
            status, data = call("POST", "/api/cells/line-3-pick/map", json.dumps({"points": pts}))
            want = json.loads(data)["points"]
            for p, w in zip(pts, want):
                xyz, inside = parse_ok(c.ask(f"MAP line-3-pick {p['u']!r} {p['v']!r}"))
                assert np.all(np.abs(xyz - [w["x"], w["y"], w["z"]]) <= 0.5e-6 * (1 + 1e-9)), (expect_id, xyz, w)
                assert inside == w["inside"]
        c.close()
    finally:
        _stop(proc)


def test_serve_with_a_token_needs_auth_on_the_robot_port(tmp_path):
    proc, port, rport = _start(tmp_path, env={"EYETOHAND_TOKEN": TOKEN})
    try:
        assert "token required" in proc.stdout.readline().decode()
        for _ in range(200):
            try:
                c = Client(socket.create_connection(("127.0.0.1", rport), timeout=10))
                break
            except OSError:
                time.sleep(0.05)
        assert c.ask("PING") == "ERR send AUTH <token> first"
        assert c.ask("AUTH " + TOKEN) == "OK"
        assert c.ask("PING") == "PONG"
        c.close()
    finally:
        _stop(proc)


@pytest.mark.slow
def test_serve_robot_port_in_use(tmp_path):
    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen()
    try:
        port = free_port()
        r = subprocess.run([sys.executable, "-m", "eyetohand", "serve", "--port", str(port), "--robot-port",
                            str(busy.getsockname()[1]), "--data-dir", str(tmp_path / "cals")],
                           capture_output=True, text=True, timeout=60,
                           env={k: v for k, v in os.environ.items() if k != "EYETOHAND_TOKEN"})
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(lines) == 1, r.stderr
        assert f"--robot-port {busy.getsockname()[1]}: cannot listen on 127.0.0.1" in lines[0]
    finally:
        busy.close()


def test_a_pixel_mapped_beyond_the_reply_limit_is_refused(link, cals):
    """u = 1e150 through the paper model is a finite robot x of about 6e149 mm: written in fixed
    point it was a reply of 466 characters (940 for u = 1e308), far over RAPID's 80.  It is
    refused, alone and when mapped together with other requests, and the connection stays usable."""
    cal = cals["line-3-pick"]
    x = cal.map([1e150, 800.0])[0]
    assert np.isfinite(x) and abs(x) > 1e9                       # finite, so not the NOT_FINITE case
    c = link.connect()
    want = (f"ERR the pixel maps to x = {x:.3g} mm, beyond 1e+09 mm (far outside the calibrated area); "
            "it cannot be mapped")
    assert c.ask("MAP line-3-pick 1e150 800") == want
    assert c.ask("MAPT line-3-pick 1e150 800") == "(-3,0,0,0,0)"
    c.send(b"MAP line-3-pick 1e150 800\nMAP line-3-pick 700 800\n")          # pipelined: one flush
    assert c.reply() == want
    check_reply(c.reply(), cal, (700.0, 800.0))
    assert c.ask("PING") == "PONG"
    c.close()

    async def together():
        futs = [link.link.submit(cal, u, 800.0, None, None) for u in (700.0, 1e150, 701.0)]
        return await asyncio.gather(*futs, return_exceptions=True)
    got = asyncio.run_coroutine_threadsafe(together(), link.loop).result(10)
    assert isinstance(got[1], eh.MappingError) and str(got[1]) == want[4:]
    assert np.array_equal(got[0][:3], cal.map([700.0, 800.0])) and np.array_equal(got[2][:3], cal.map([701.0, 800.0]))


def test_a_token_of_control_bytes_is_shown_short(link):
    # 100 NUL bytes were echoed as 400 characters of escapes: a 234-byte reply, over RAPID's 80
    c = link.connect()
    c.send(b"\x00" * 100 + b"\n")
    reply = c.reply()
    assert reply == "ERR unknown command '" + "\\x00" * 10 + "...'; send MAP, MAPT, MAPZ, MAPZT, PING, AUTH or QUIT"
    long_key = c.ask("MAP " + "k" * 500 + " 700 800")
    assert long_key == "ERR unknown cell or calibration '" + "k" * 40 + "...'" and len(long_key) < 80
    assert c.ask("PING") == "PONG"
    c.close()
