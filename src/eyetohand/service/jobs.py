"""Background calibration jobs: a long optimizer run followed generation by generation.

``POST /api/jobs`` queues a calibration; at most ``max_workers`` run at once
in worker threads (numpy releases the GIL in the heavy parts, and the event
loop that serves ``/map`` stays free).  The optimizer's progress callback
``progress(generation, n_generations, best)`` records the fitness history,
which ``GET /api/jobs/{id}`` and the event stream report.

``POST /api/calibrations`` runs its fit as a job too (and waits for it), so
one limit bounds every fit the service runs.  With ``records`` (the
registry, :class:`eyetohand.registry.Registry`), each job keeps a small
record in the database (state, result, error; not the history), written when
it is queued, starts and ends.  A job this process does not know is looked up
there: another instance's job shows its recorded state, and a job that was
queued or running when its process died is reported as ``interrupted``.
"""

from __future__ import annotations

import datetime as _dt
import re
import secrets
import threading
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Callable

from sqlalchemy.exc import SQLAlchemyError

from ..core.errors import EyetohandError

JOB_ID_RE = re.compile(r"[0-9a-f]{12}")
FINISHED = ("done", "failed", "cancelled", "interrupted")


class JobCancelled(Exception):
    """Raised inside the progress callback to stop a cancelled job."""


class TooManyJobs(Exception):
    """The queue is full (the service answers 429)."""


@dataclass
class Job:
    """State of one calibration job (read by the API, written by its worker)."""

    id: str
    request: dict[str, Any]
    state: str = "queued"          # queued | running | done | failed | cancelled | interrupted
    generation: int = 0
    n_generations: int = 0
    best: float | None = None
    history: list[float] = field(default_factory=list)
    result: str | None = None      # calibration id when done
    error: str | None = None
    created: str = field(default_factory=lambda: _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"))
    cancel: bool = False
    version: int = 0               # bumped on every change (the event stream waits on it)
    failure: BaseException | None = field(default=None, repr=False)   # what made it fail (for a waiting caller)
    future: Future | None = field(default=None, repr=False)           # done when the worker is finished

    def snapshot(self, since: int = 0) -> dict[str, Any]:
        """JSON view; ``history`` from index ``since`` on (the whole history by default)."""
        return {"id": self.id, "state": self.state, "generation": self.generation,
                "n_generations": self.n_generations, "best": self.best,
                "history_from": since, "history": self.history[since:], "result": self.result,
                "error": self.error, "created": self.created,
                "model": self.request.get("model"), "optimizer": self.request.get("optimizer")}

    @property
    def finished(self) -> bool:
        return self.state in FINISHED

    def record(self) -> dict[str, Any]:
        """The small record kept on disk (no history)."""
        return {"id": self.id, "state": self.state, "generation": self.generation,
                "n_generations": self.n_generations, "best": self.best, "result": self.result,
                "error": self.error, "created": self.created,
                "request": {k: self.request.get(k) for k in ("model", "optimizer")}}


class JobManager:
    """Runs ``work(job, progress) -> calibration id`` for queued jobs.

    Parameters
    ----------
    max_workers : int
        Jobs running at once.
    max_pending : int
        Queued plus running jobs accepted before :class:`TooManyJobs`.
    keep : int
        Finished jobs remembered (oldest forgotten first).
    records : optional
        Where job records are kept: an object with ``save_job(record)``,
        ``job_records(jid=None, limit=100)`` (newest first, unfinished jobs of a
        process that is gone reported ``interrupted``), ``prune_jobs(keep)`` and
        ``interrupt_own()`` (the registry).
    """

    def __init__(self, max_workers: int = 2, max_pending: int = 8, keep: int = 100, records: Any = None):
        self._pool = ThreadPoolExecutor(max_workers=max_workers, thread_name_prefix="eyetohand-job")
        self._jobs: dict[str, Job] = {}
        self._lock = threading.Lock()
        self.changed = threading.Condition(self._lock)
        self.max_pending = max_pending
        self.keep = keep
        self.records = records
        self.stopping = False

    def submit(self, request: dict[str, Any], work: Callable[[Job, Callable[[int, int, float], None]], str]) -> Job:
        with self._lock:
            pending = sum(1 for j in self._jobs.values() if not j.finished)
            if pending >= self.max_pending:
                raise TooManyJobs(f"{pending} jobs are queued or running; wait for one to finish")
            job = Job(id=secrets.token_hex(6), request=request)
            self._save(job, strict=True)        # a full disk refuses the job now, not later
            self._jobs[job.id] = job
            self._forget_old()
        job.future = self._pool.submit(self._run, job, work)
        return job

    def get(self, jid: str) -> Job | None:
        """A job of this process, else its record (another instance's, or one from before a restart)."""
        job = self._jobs.get(jid)
        if job is not None or self.records is None or not JOB_ID_RE.fullmatch(jid or ""):
            return job
        recs = self.records.job_records(jid=jid, limit=1)
        return job_from_record(recs[0]) if recs else None

    def list(self) -> list[Job]:
        """This process's jobs, newest first, then the recorded jobs of other instances and earlier runs."""
        mine = list(reversed(list(self._jobs.values())))      # newest first (insertion order)
        if self.records is None:
            return mine
        others = [job_from_record(r) for r in self.records.job_records(limit=self.keep)
                  if r["id"] not in self._jobs]
        return mine + others

    def cancel(self, jid: str) -> Job | None:
        job = self._jobs.get(jid)
        if job is not None and not job.finished:
            with self._lock:
                job.cancel = True
                if job.state == "queued":
                    job.state = "cancelled"
                self._bump(job)
            self._save(job)
        return job

    def shutdown(self) -> None:
        self.stopping = True             # jobs stopped now end "interrupted", not "cancelled"
        for j in list(self._jobs.values()):
            j.cancel = True
        self._pool.shutdown(wait=False, cancel_futures=True)
        if self.records is not None:
            try:
                self.records.interrupt_own()
            except SQLAlchemyError:
                pass          # the next reader sees this instance gone and reports its jobs interrupted

    # ----------------------------------------------------------------- worker
    def _run(self, job: Job, work: Callable[..., str]) -> None:
        with self._lock:
            if job.cancel:
                job.state = "cancelled"
                self._bump(job)
                return
            job.state = "running"
            self._bump(job)
        self._save(job)

        def progress(gen: int, n_gen: int, best: float) -> None:
            with self._lock:
                job.generation = int(gen)
                job.n_generations = int(n_gen)
                job.best = float(best)
                job.history.append(float(best))
                self._bump(job)
            if job.cancel:
                raise JobCancelled()

        try:
            cid = work(job, progress)
        except JobCancelled:
            state, error, cid = "cancelled", None, None
            failure = None
            if self.stopping:
                state, error = "interrupted", "the service stopped before this job finished; submit it again"
        except EyetohandError as exc:
            state, error, cid, failure = "failed", str(exc), None, exc
        except OSError as exc:  # the data folder: full, read-only, gone
            state, error, cid, failure = "failed", f"cannot write the data folder: {exc.strerror or exc}", None, exc
        except SQLAlchemyError as exc:  # the registry database: full, locked, unreachable
            msg = str(getattr(exc, "orig", None) or exc).strip().splitlines()[0]
            state, error, cid, failure = "failed", f"cannot write the registry: {msg}", None, exc
        except Exception as exc:  # a bug: keep the service up, report it on the job
            state, error, cid, failure = "failed", f"internal error: {type(exc).__name__}: {exc}", None, exc
        else:
            state, error, failure = "done", None, None
        with self._lock:
            job.state, job.error, job.result, job.failure = state, error, cid, failure
            self._bump(job)
        self._save(job)

    def _bump(self, job: Job) -> None:
        job.version += 1
        self.changed.notify_all()

    def _forget_old(self) -> None:
        done = [j for j in self._jobs.values() if j.finished]
        for j in sorted(done, key=lambda j: j.created)[:max(0, len(done) - self.keep)]:
            del self._jobs[j.id]

    # ----------------------------------------------------------------- records in the registry
    def _save(self, job: Job, strict: bool = False) -> None:
        if self.records is None:
            return
        try:
            self.records.save_job(job.record())
            if job.finished:
                self.records.prune_jobs(self.keep)
        except SQLAlchemyError:
            if strict:
                raise
            # later writes: the job's state in memory stays right; only a restart would miss it


def job_from_record(d: dict[str, Any]) -> Job:
    """A read-only Job from its stored record."""
    return Job(id=str(d["id"]), request=dict(d.get("request") or {}), state=str(d["state"]),
               generation=int(d.get("generation") or 0), n_generations=int(d.get("n_generations") or 0),
               best=d.get("best"), result=d.get("result"), error=d.get("error"), created=str(d.get("created") or ""))
