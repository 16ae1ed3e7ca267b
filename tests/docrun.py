"""The documents' examples, run as written, their output compared with the text (numbers within a tolerance).

``tests/test_docs.py`` runs every document through :func:`run_document`; a maintainer regenerates a
document's outputs with ``python -m tests.docrun --update docs/workflow.md`` and reviews the diff (the tests
never update).  ``python -m tests.docrun --list`` shows, block by block, what is run.

Which blocks are run
--------------------
A document's fenced blocks (three backquotes) run in order, in one empty temporary folder per document, so
later blocks use the files earlier ones made.  The folder holds a link ``src`` to the repository's ``src``
(the README's commands are given from the repository's folder); commands find this Python's ``bin``
first on ``PATH`` (``eyetohand``, ``python``), with ``OPENBLAS_NUM_THREADS=1``, no ``EYETOHAND_*``
variables, and a default data folder inside the folder.  A block is run when it is one of:

* a **shell session**: it has a line that starts with ``$ ``.  Each ``$ `` line is a command run by
  ``bash`` (``set -o pipefail``; a line ending in ``\\`` continues on the next); the lines up to the next
  ``$ `` line are its output, stdout and stderr together in the order they were written, as a terminal shows
  them.  Blank lines at the end of an output separate commands and are not compared.  A last output line
  ``[exit N]`` is the command's exit status; without it the command must exit 0.  A line ``...`` stands for
  lines of the output the document leaves out (any number).  A command ending in `` &`` runs in the
  background until the end of the document; the runner waits until the ports it is given (``port=``
  below) accept connections, and its output is not compared (the document shows none).  The folder's
  absolute path in an output is written ``$PWD`` in the document.
* a **robot-link session**: every line starts with ``> `` (a request) or ``< `` (the reply), sent over
  one TCP connection to the ``--robot-port`` of the last ``eyetohand serve ... &`` of the document.
* a **file**: a block with a ``file=NAME`` marker (below) is written to ``NAME`` in the folder when it is
  reached, as a reader would save it (``make_shots.py`` of the README, then ``$ python make_shots.py``).

Not run, by kind (they show no output to compare): code without its output (library calls in prose,
client programs for robot controllers, URScript and RAPID), commands shown without their output
(installation, ``make`` targets, benchmarks, whose results are in ``benchmarks/results/``), output
excerpts without their command, diagrams and file excerpts.

Markers
-------
An HTML comment ``<!-- doc: KEY=VALUE ... -->`` (invisible on the rendered page; values with blanks in
quotes) on the line just above a block's opening fence sets options for that block; one anywhere else sets
the document's options for the blocks after it.  Keys:

* ``rtol=R``: numbers may differ by ``R`` relative (for figures of iterative fits and random draws whose
  last bits differ between CPUs and BLAS builds); ``atol=A``: by ``A`` absolute (numbers at the level of
  rounding noise, ``4.6e-18``).
* ``vary=TEXT`` (repeatable; for the block and the ones after it): ``TEXT`` in the document stands for
  a value that differs from run to run (a creation time, a calibration id or key).  In an output it
  matches any text of its shape (the same characters, each letter or digit standing for any letter or
  digit); the value printed there replaces ``TEXT`` in the later commands, requests and outputs of the
  document, which must then show the same.
* ``port=N`` (repeatable; for the block and the ones after it): the TCP port ``N`` in commands is
  replaced by a free port (and that port by ``N`` in outputs), so that runs in parallel do not collide.
* ``file=NAME``: the block is the file ``NAME`` (above).

Numbers
-------
Each output line is compared as text except its numbers (runs of blanks match runs of blanks).  An
integer (no ``.`` and no exponent: counts, ids, exit statuses) must be equal; a number printed with a
fraction or an exponent may differ by one unit in its last printed digit (``0.03222`` for ``0.03223``),
or by the block's ``rtol`` / ``atol`` when larger.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOCUMENTS = ("README.md", "docs/*.md")

NUMBER = r"[-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?"
_NUMBER = re.compile(NUMBER)
_MARKER = re.compile(r"^\s*<!--\s*doc:(.*?)-->\s*$")
_EXIT = re.compile(r"^\[exit (\d+)\]$")
ELISION = "..."
OPTIONAL_PROGRAMS = ("curl",)     # used by documents, not always installed
COMMAND_TIMEOUT = 900.0      # seconds for one command
READY_TIMEOUT = 60.0         # seconds for a background server to listen


class DocError(Exception):
    """A document that cannot be run as written (a bad marker, a session without a server, ...)."""


# --------------------------------------------------------------------------- parsing

@dataclass
class Options:
    rtol: float = 0.0
    atol: float = 0.0
    vary: tuple[str, ...] = ()
    ports: tuple[int, ...] = ()
    file: str | None = None

    def merged(self, other: "Options") -> "Options":
        """These options with ``other``'s on top (tolerances and files replaced, vary and ports added)."""
        return Options(rtol=other.rtol or self.rtol, atol=other.atol or self.atol,
                       vary=self.vary + other.vary, ports=self.ports + other.ports, file=other.file)


def parse_marker(text: str, where: str) -> Options:
    """The options of one ``<!-- doc: ... -->`` marker's content."""
    opts = Options()
    try:
        words = shlex.split(text)
    except ValueError as exc:
        raise DocError(f"{where}: marker {text.strip()!r}: {exc}") from None
    for word in words:
        key, eq, value = word.partition("=")
        if not eq or not value:
            raise DocError(f"{where}: marker item {word!r} is not KEY=VALUE")
        try:
            if key in ("rtol", "atol"):
                v = float(value)
                if not v >= 0 or v == float("inf"):
                    raise ValueError
                setattr(opts, key, v)
            elif key == "vary":
                opts.vary += (value,)
            elif key == "port":
                opts.ports += (int(value),)
            elif key == "file":
                opts.file = value
            else:
                raise DocError(f"{where}: unknown marker key {key!r} (rtol, atol, vary, port, file)")
        except ValueError:
            raise DocError(f"{where}: marker {key}={value!r} is not a valid value") from None
    return opts


@dataclass
class Output:
    """An expected output line: its line number in the document (1-based) and its text."""
    line: int
    text: str


@dataclass
class Step:
    """One command of a shell session, or one request of a robot-link session."""
    line: int                          # of the command / request in the document
    command: str
    expected: list[Output] = field(default_factory=list)
    background: bool = False

    @property
    def exit_status(self) -> tuple[int, int | None]:
        """(expected exit status, its line number or None when the document shows none)."""
        body = self.compared()
        if body and _EXIT.match(body[-1].text):
            return int(_EXIT.match(body[-1].text).group(1)), body[-1].line
        return 0, None

    def compared(self) -> list[Output]:
        """The expected lines without the blank lines at the end (separators between commands)."""
        out = list(self.expected)
        while out and not out[-1].text.strip():
            out.pop()
        return out

    def lines(self) -> list[Output]:
        """The expected output proper: without the trailing blank lines and the ``[exit N]`` line."""
        out = self.compared()
        return out[:-1] if self.exit_status[1] is not None else out


@dataclass
class Block:
    doc: str                           # path relative to the repository
    line: int                          # of the opening fence
    info: str                          # the fence's info string (python, sh, ...)
    body: list[Output]
    options: Options
    kind: str = "skip"                 # shell, robot, file or skip
    steps: list[Step] = field(default_factory=list)

    @property
    def where(self) -> str:
        return f"{self.doc} block at line {self.line}"


def _shell_steps(block: Block) -> list[Step]:
    steps: list[Step] = []
    lines = block.body
    i = 0
    while i < len(lines):
        text = lines[i].text
        if text.startswith("$ "):
            cmd, start = text[2:], lines[i].line
            while cmd.endswith("\\") and i + 1 < len(lines):
                i += 1
                cmd += "\n" + lines[i].text
            background = cmd.rstrip().endswith(" &")
            if background:
                cmd = cmd.rstrip()[:-2].rstrip()
            steps.append(Step(start, cmd, background=background))
        elif not steps:
            raise DocError(f"{block.where}, line {lines[i].line}: output before the first '$ ' command")
        else:
            steps[-1].expected.append(lines[i])
        i += 1
    return steps


def _robot_steps(block: Block) -> list[Step]:
    steps: list[Step] = []
    for out in block.body:
        if out.text.startswith("> "):
            steps.append(Step(out.line, out.text[2:]))
        elif out.text.startswith("< ") and steps:
            steps[-1].expected.append(Output(out.line, out.text[2:]))
        else:
            raise DocError(f"{block.where}, line {out.line}: a robot-link session has only '> ' and '< ' lines")
    return steps


def _is_robot_session(body: list[Output]) -> bool:
    texts = [o.text for o in body if o.text.strip()]
    return bool(texts) and texts[0].startswith("> ") and all(t[:2] in ("> ", "< ") for t in texts) \
        and any(t.startswith("< ") for t in texts)


def parse_document(doc: str, text: str | None = None) -> list[Block]:
    """Every fenced block of the document ``doc`` (a path relative to the repository), classified."""
    if text is None:
        text = (ROOT / doc).read_text(encoding="utf-8")
    lines = text.splitlines()
    doc_opts = Options()
    blocks: list[Block] = []
    i = 0
    while i < len(lines):
        m = _MARKER.match(lines[i])
        if m:
            opts = parse_marker(m.group(1), f"{doc} line {i + 1}")
            if not (i + 1 < len(lines) and lines[i + 1].startswith("```")):
                if opts.file:
                    raise DocError(f"{doc} line {i + 1}: file= belongs just above a block's opening fence")
                doc_opts = doc_opts.merged(opts)
            i += 1
            continue
        if lines[i].startswith("```"):
            start = i
            mark = _MARKER.match(lines[i - 1]) if i else None
            opts = doc_opts.merged(parse_marker(mark.group(1), f"{doc} line {i}") if mark else Options())
            i += 1
            body: list[Output] = []
            while i < len(lines) and not lines[i].startswith("```"):
                body.append(Output(i + 1, lines[i]))
                i += 1
            if i == len(lines):
                raise DocError(f"{doc} line {start + 1}: a block that is never closed")
            block = Block(doc, start + 1, lines[start][3:].strip(), body, opts)
            if opts.file:
                block.kind = "file"
            elif any(o.text.startswith("$ ") for o in body):
                block.kind, block.steps = "shell", _shell_steps(block)
            elif _is_robot_session(body):
                block.kind, block.steps = "robot", _robot_steps(block)
            blocks.append(block)
        i += 1
    return blocks


def documents() -> list[str]:
    """The documents checked: README.md and docs/*.md, relative to the repository."""
    out: list[str] = []
    for pattern in DOCUMENTS:
        out += sorted(str(p.relative_to(ROOT)) for p in ROOT.glob(pattern))
    return out


# --------------------------------------------------------------------------- comparing

def _unit(s: str) -> float | None:
    """One unit in the last printed digit of the number ``s``; None for an integer."""
    mant, _, exp = s.lower().partition("e")
    frac = mant.partition(".")[2]
    if not frac and not exp:
        return None
    return float(f"1e{int(exp or 0) - len(frac)}")


def numbers_agree(expected: str, got: str, rtol: float = 0.0, atol: float = 0.0) -> tuple[bool, float]:
    """Whether the printed number ``got`` is ``expected`` within the tolerance; and that tolerance."""
    units = [u for u in (_unit(expected), _unit(got)) if u is not None]
    e, g = float(expected), float(got)
    tol = max([atol, rtol * abs(e)] + units)
    if expected == got:
        return True, tol
    # the printed values are decimal; as doubles their difference may exceed the unit by an ulp or two
    return abs(e - g) <= tol + 2 * math.ulp(max(abs(e), abs(g))), tol


def _shape(text: str) -> str:
    """The regex of values shaped like ``text``: each letter or digit any letter or digit, the rest as is."""
    body = "".join("[0-9A-Za-z]" if c.isalnum() else re.escape(c) for c in text)
    return f"(?<![0-9A-Za-z]){body}(?![0-9A-Za-z])"


@dataclass
class Context:
    """What a document's run has learned: the values of its ``vary`` texts, its ports."""
    vary: dict[str, str] = field(default_factory=dict)        # document text -> the value printed
    ports: dict[int, int] = field(default_factory=dict)       # document port -> the free port used

    def to_run(self, text: str, where: str = "") -> str:
        """A command or request of the document as it is run: learned values and free ports in."""
        for doc_text, value in self.vary.items():
            text = text.replace(doc_text, value)
        for doc_port, port in self.ports.items():
            text = re.sub(rf"(?<![\d.]){doc_port}(?!\d)", str(port), text)
        return text

    def ports_back(self, text: str) -> str:
        """An output line with the free ports used written as the document's ports."""
        for doc_port, port in self.ports.items():
            text = re.sub(rf"(?<![\d.]){port}(?!\d)", str(doc_port), text)
        return text

    def to_doc(self, text: str) -> str:
        """An output line as the document writes it: learned values back to their text."""
        for doc_text, value in self.vary.items():
            text = text.replace(value, doc_text)
        return text


def _line_pattern(expected: str, vary: tuple[str, ...], ctx: Context) -> tuple[str, list[tuple[str, str]]]:
    """The regex an output line must match and what its groups are: ("number", text) or ("vary", text)."""
    pieces: list[tuple[str, str]] = [("text", expected.rstrip())]
    for v in vary:                     # cut out the vary texts first: a time or an id holds numbers
        cut: list[tuple[str, str]] = []
        for kind, s in pieces:
            if kind != "text":
                cut.append((kind, s))
                continue
            for k, part in enumerate(s.split(v)):
                if k:
                    cut.append(("vary", v))
                cut.append(("text", part))
        pieces = cut
    regex, groups = [], []
    for kind, s in pieces:
        if kind == "vary":
            if s in ctx.vary:
                regex.append(re.escape(ctx.vary[s]))
            else:
                regex.append(f"({_shape(s)})")
                groups.append(("vary", s))
            continue
        pos = 0
        for m in _NUMBER.finditer(s):
            regex.append(_text_regex(s[pos:m.start()]))
            regex.append(f"({NUMBER})")
            groups.append(("number", m.group()))
            pos = m.end()
        regex.append(_text_regex(s[pos:]))
    return "".join(regex), groups


def _text_regex(s: str) -> str:
    return "".join(" +" if part.isspace() else re.escape(part) for part in re.split(r"( +)", s) if part)


@dataclass
class Mismatch:
    """Why an output differs from the document."""
    line: int                          # in the document
    message: str


def compare_line(exp: Output, got: str, opts: Options, ctx: Context) -> tuple[Mismatch | None, dict[str, str]]:
    """Compare one output line with the document's; (mismatch or None, the vary values it shows)."""
    regex, groups = _line_pattern(exp.text, opts.vary, ctx)
    m = re.fullmatch(regex, got.rstrip())
    if m is None:
        return Mismatch(exp.line, f"text differs:\n    document: {exp.text}\n    output:   {got}"), {}
    learned: dict[str, str] = {}
    for (kind, text), value in zip(groups, m.groups()):
        if kind == "vary":
            if learned.setdefault(text, value) != value:
                return Mismatch(exp.line, f"{text!r} stands for two values here: {learned[text]!r} and "
                                          f"{value!r}:\n    output:   {got}"), {}
            continue
        ok, tol = numbers_agree(text, value, opts.rtol, opts.atol)
        if not ok:
            return Mismatch(exp.line, f"number {text} in the document, {value} in the output (tolerance "
                                      f"{tol:.3g}):\n    document: {exp.text}\n    output:   {got}"), {}
    return None, learned


def compare_output(expected: list[Output], got: list[str], opts: Options,
                   ctx: Context) -> list[Mismatch]:
    """Compare an output with the document's lines (``...`` lines match any number of lines).  Learned
    vary values go into ``ctx`` when the whole output agrees."""
    segments: list[list[Output]] = [[]]
    for out in expected:
        if out.text.strip() == ELISION:
            segments.append([])
        else:
            segments[-1].append(out)
    learned: dict[str, str] = {}
    local = Context(dict(ctx.vary), ctx.ports)

    def segment_at(seg: list[Output], pos: int) -> Mismatch | None:
        trial: dict[str, str] = {}
        for k, exp in enumerate(seg):
            mis, new = compare_line(exp, got[pos + k], opts, Context({**local.vary, **trial}, ctx.ports))
            if mis:
                return mis
            trial.update(new)
        learned.update(trial)
        local.vary.update(trial)
        return None

    if len(segments) == 1:
        seg = segments[0]
        for k, exp in enumerate(seg):
            if k >= len(got):
                return [Mismatch(exp.line, f"the output ends here (it has {len(got)} lines, the document "
                                           f"{len(seg)}); missing:\n    document: {exp.text}")]
            mis, new = compare_line(exp, got[k], opts, local)
            if mis:
                return [mis]
            learned.update(new)
            local.vary.update(new)
        if len(got) > len(seg):
            line = seg[-1].line if seg else 0
            extra = "\n".join(f"    output:   {s}" for s in got[len(seg):len(seg) + 5])
            return [Mismatch(line, f"the output has {len(got) - len(seg)} more lines than the document:\n{extra}")]
        ctx.vary.update(learned)
        return []

    first, *middle, last = segments
    if len(first) > len(got):
        return [Mismatch(first[0].line, f"the output has {len(got)} lines, fewer than the document shows")]
    if first and (mis := segment_at(first, 0)):
        return [mis]
    pos = len(first)
    end = len(got) - len(last)
    for seg in middle:
        if not seg:
            continue
        while pos + len(seg) <= end and segment_at(seg, pos):
            pos += 1
        if pos + len(seg) > end:
            return [Mismatch(seg[0].line, "lines not found in the output after the elided ones:\n    document: "
                             + seg[0].text)]
        pos += len(seg)
    if last:
        if end < pos:
            return [Mismatch(last[0].line, "the output is shorter than the lines the document shows")]
        if mis := segment_at(last, end):
            return [mis]
    ctx.vary.update(learned)
    return []


def check_step(block: Block, step: Step, got: list[str], status: int, ctx: Context) -> list[str]:
    """What differs between a command's output and exit status and the document's, one message each,
    naming the document, the block, the line and the command."""
    want_status, status_line = step.exit_status
    problems = compare_output(step.lines(), got, block.options, ctx)
    if status != want_status:
        shown = f"[exit {want_status}]" if status_line else "no [exit N] (so 0)"
        problems.append(Mismatch(status_line or step.line, f"exit status {status}, the document shows {shown}"))
    tail = "\n".join(f"    | {s}" for s in got[:80])
    return [f"{block.doc} line {mis.line or step.line} (block at line {block.line}): `{step.command}`: "
            f"{mis.message}\n  the whole output:\n{tail}" for mis in problems]


# --------------------------------------------------------------------------- running

def _free_port() -> int:
    with socket.create_server(("127.0.0.1", 0)) as s:
        return s.getsockname()[1]


def _listening(port: int) -> bool:
    try:
        socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
        return True
    except OSError:
        return False


@dataclass
class Result:
    """What running a document found."""
    doc: str
    mismatches: list[str] = field(default_factory=list)
    edits: dict[int, list[str]] = field(default_factory=dict)   # first doc line (1-based) -> new lines
    removed: dict[int, int] = field(default_factory=dict)       # first doc line -> how many lines replaced
    ran: int = 0                                                 # commands and requests run


class Runner:
    """Runs one document's blocks in order in a temporary folder."""

    def __init__(self, doc: str, folder: Path, update: bool = False):
        self.doc, self.folder, self.update = doc, folder, update
        self.ctx = Context()
        self.declared: tuple[str, ...] = ()          # the vary texts declared so far
        self.background: list[tuple[subprocess.Popen, Step, Path]] = []
        self.result = Result(doc)
        bin_dir = Path(sys.executable).parent
        self.env = {k: v for k, v in os.environ.items() if not k.startswith("EYETOHAND_")}
        self.env.update(PATH=f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}", OPENBLAS_NUM_THREADS="1",
                        PYTHONUNBUFFERED="1", MPLBACKEND="Agg", XDG_DATA_HOME=str(folder / ".data"))

    # ---- the pieces
    def run(self, blocks: list[Block]) -> Result:
        self.folder.mkdir(parents=True, exist_ok=True)
        (self.folder / "src").symlink_to(ROOT / "src")
        try:
            for block in blocks:
                for port in block.options.ports:
                    self.ctx.ports.setdefault(port, _free_port())
                self.declared = tuple(dict.fromkeys(self.declared + block.options.vary))
                block.options = dataclasses.replace(block.options, vary=self.declared)
                if block.kind == "file":
                    (self.folder / block.options.file).write_text(
                        "".join(o.text + "\n" for o in block.body), encoding="utf-8")
                elif block.kind == "shell":
                    for step in block.steps:
                        self._shell(block, step)
                elif block.kind == "robot":
                    self._robot(block)
        finally:
            self._stop_background()
        return self.result

    def _shell(self, block: Block, step: Step) -> None:
        cmd = self.ctx.to_run(step.command)
        self._check_vary_known(block, step.command, step.line)
        self.result.ran += 1
        if step.background:
            if step.compared():
                raise DocError(f"{block.where}, line {step.line}: a background command (&) shows no output")
            self._start_background(block, step, cmd)
            return
        try:
            run = subprocess.run(["bash", "-c", "set -o pipefail\n" + cmd], cwd=self.folder, env=self.env,
                                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT, timeout=COMMAND_TIMEOUT)
        except subprocess.TimeoutExpired:
            self._fail(block, step.line, f"`{step.command}` did not end within {COMMAND_TIMEOUT:.0f} s")
            return
        got = [self._as_doc(s) for s in run.stdout.decode("utf-8", "replace").splitlines()]
        while got and not got[-1].strip():
            got.pop()
        self._check(block, step, got, run.returncode)

    def _robot(self, block: Block) -> None:
        port = self._robot_port(block)
        with socket.create_connection(("127.0.0.1", port), timeout=30) as sock:
            reader = sock.makefile("rb")
            for step in block.steps:
                self._check_vary_known(block, step.command, step.line)
                self.result.ran += 1
                sock.sendall(self.ctx.to_run(step.command).encode("ascii") + b"\n")
                got = []
                for _ in step.expected or [None]:
                    line = reader.readline()
                    if not line:
                        break
                    got.append(self._as_doc(line.decode("ascii", "replace").rstrip("\r\n")))
                self._check(block, step, got, 0)

    def _as_doc(self, line: str) -> str:
        """An output line with the folder's path written ``$PWD`` and the free ports as the document's."""
        for path in {str(self.folder.resolve()), str(self.folder)}:
            line = line.replace(path, "$PWD")
        return self.ctx.ports_back(line)

    def _robot_port(self, block: Block) -> int:
        for proc, step, _ in reversed(self.background):
            m = re.search(r"--robot-port[ =](\d+)", step.command)
            if m:
                doc_port = int(m.group(1))
                return self.ctx.ports.get(doc_port, doc_port)
        raise DocError(f"{block.where}: a robot-link session needs an `eyetohand serve --robot-port PORT ... &` "
                       "earlier in the document")

    def _start_background(self, block: Block, step: Step, cmd: str) -> None:
        log = self.folder / f".background-{len(self.background)}.log"
        with open(log, "wb") as fh:
            proc = subprocess.Popen(["bash", "-c", "exec " + cmd], cwd=self.folder, env=self.env, stdout=fh,
                                    stderr=subprocess.STDOUT, start_new_session=True)
        self.background.append((proc, step, log))
        ports = [p for d, p in self.ctx.ports.items() if re.search(rf"(?<![\d.]){d}(?!\d)", step.command)]
        t0 = time.monotonic()
        while not all(_listening(p) for p in ports):
            if proc.poll() is not None or time.monotonic() - t0 > READY_TIMEOUT:
                self._fail(block, step.line, f"`{step.command}` did not start listening on {ports}:\n"
                           + log.read_text(errors="replace"))
                return
            time.sleep(0.05)

    def _stop_background(self) -> None:
        for proc, _, _ in self.background:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGTERM)
                try:
                    proc.wait(15)
                except subprocess.TimeoutExpired:
                    os.killpg(proc.pid, signal.SIGKILL)
                    proc.wait()

    def _check_vary_known(self, block: Block, text: str, line: int) -> None:
        for v in block.options.vary:
            if v in text and v not in self.ctx.vary:
                raise DocError(f"{block.where}, line {line}: {v!r} (vary) is used before an output showed "
                               "its value")

    def _fail(self, block: Block, line: int, message: str) -> None:
        self.result.mismatches.append(f"{self.doc} line {line} (block at line {block.line}): {message}")

    def _check(self, block: Block, step: Step, got: list[str], status: int) -> None:
        problems = check_step(block, step, got, status, self.ctx)
        self.result.mismatches += problems
        if problems and self.update:
            self._rewrite(block, step, got, status)

    # ---- update mode
    def _rewrite(self, block: Block, step: Step, got: list[str], status: int) -> None:
        """The document's output lines of ``step`` replaced by ``got`` (the document's elisions kept)."""
        self._learn_from(block, step, got)
        got = [self.ctx.to_doc(s) for s in got]
        want = step.lines()
        segments: list[list[Output]] = [[]]
        for out in want:
            segments.append([]) if out.text.strip() == ELISION else segments[-1].append(out)
        if len(segments) == 1:
            new = got
        elif len(segments) == 2:
            head, tail = len(segments[0]), len(segments[1])
            if head + tail > len(got):
                raise DocError(f"{block.where}, line {step.line}: the output is shorter than the lines around "
                               "'...'; edit this block by hand")
            new = got[:head] + [ELISION] + (got[len(got) - tail:] if tail else [])
        else:
            raise DocError(f"{block.where}, line {step.line}: more than one '...' in an output that changed; "
                           "edit this block by hand")
        prefix = "< " if block.kind == "robot" else ""
        new = [prefix + s for s in new]
        if status != 0 or step.exit_status[1] is not None:
            new.append(f"{prefix}[exit {status}]")
        old = step.compared()
        first = old[0].line if old else (step.line + step.command.count("\n") + 1)
        self.result.edits[first] = new
        self.result.removed[first] = len(old)

    def _learn_from(self, block: Block, step: Step, got: list[str]) -> None:
        """Vary values of a changed output, found by their shape: on the line where the document shows
        the text, or anywhere in the output when the document shows it nowhere; used when one value fits."""
        lines = step.lines()
        for v in block.options.vary:
            if v in self.ctx.vary:
                continue
            at = [k for k, exp in enumerate(lines) if v in exp.text]
            where = [got[k] for k in at if k < len(got)] if at else got
            found = {m for s in where for m in re.findall(_shape(v), s)}
            if len(found) == 1:
                self.ctx.vary[v] = found.pop()


def run_document(doc: str | Path, update: bool = False, folder: Path | None = None) -> Result:
    """Run the document ``doc`` (a path relative to the repository, or any path) in ``folder`` (an empty
    one) or a temporary folder; with ``update``, write the outputs that differ back into it."""
    path = ROOT / doc
    blocks = parse_document(str(doc), path.read_text(encoding="utf-8"))
    with tempfile.TemporaryDirectory(prefix="docrun-") as tmp:
        result = Runner(str(doc), Path(folder or tmp), update=update).run(blocks)
    if update and result.edits:
        lines = path.read_text(encoding="utf-8").splitlines()
        for first in sorted(result.edits, reverse=True):
            lines[first - 1:first - 1 + result.removed[first]] = result.edits[first]
        path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return result


def commands(doc: str | Path) -> list[str]:
    """The shell commands the document's runnable blocks hold."""
    return [st.command for b in parse_document(str(doc), (ROOT / doc).read_text(encoding="utf-8"))
            if b.kind == "shell" for st in b.steps]


def missing_programs(doc: str | Path) -> list[str]:
    """Programs outside Python and the base system that the document's commands use and this machine
    lacks (``curl``)."""
    return [p for p in OPTIONAL_PROGRAMS if shutil.which(p) is None
            and any(re.search(rf"(^|[|;&]\s*){p}\b", c, re.M) for c in commands(doc))]


def describe(doc: str) -> list[str]:
    """One line per fenced block: run or not, and what."""
    out = []
    for b in parse_document(doc):
        first = next((o.text for o in b.body if o.text.strip()), "")[:70]
        what = {"shell": f"shell session, {len(b.steps)} commands", "robot": f"robot-link session, "
                f"{len(b.steps)} requests", "file": f"file {b.options.file}"}.get(b.kind, "not run")
        out.append(f"{doc}:{b.line}: {what}: {first}")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.docrun", description=__doc__.split("\n")[0])
    ap.add_argument("docs", nargs="*", help="documents relative to the repository (default: all)")
    ap.add_argument("--update", action="store_true", help="rewrite the outputs that differ in place")
    ap.add_argument("--list", action="store_true", help="list the blocks and whether they are run")
    args = ap.parse_args(argv)
    docs = args.docs or documents()
    if args.list:
        for doc in docs:
            for line in describe(doc):
                print(line)
        return 0
    bad = 0
    for doc in docs:
        t0 = time.monotonic()
        result = run_document(doc, update=args.update)
        for m in result.mismatches:
            print(m, file=sys.stderr)
        bad += bool(result.mismatches)
        state = "updated" if args.update and result.edits else ("FAIL" if result.mismatches else "ok")
        print(f"{doc}: {result.ran} commands/requests run, {state} ({time.monotonic() - t0:.1f} s)")
    return 1 if bad and not args.update else 0


if __name__ == "__main__":
    sys.exit(main())
