"""Background calibration jobs: a long optimizer run followed generation by generation.

``POST /api/jobs`` queues a calibration; at most ``max_workers`` run at once
in worker threads (numpy releases the GIL in the heavy parts, and the event
loop that serves ``/map`` stays free).  The optimizer's progress callback
``progress(generation, n_generations, best)`` records the fitness history,
which ``GET /api/jobs/{id}`` and the event stream report.
"""

from __future__ import annotations

import datetime as _dt
import secrets
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Callable

from ..errors import EyetohandError


class JobCancelled(Exception):
    """Raised inside the progress callback to stop a cancelled job."""


class TooManyJobs(Exception):
    """The queue is full (the service answers 429)."""


@dataclass
class Job:
    """State of one calibration job (read by the API, written by its worker)."""

    id: str
    request: dict[str, Any]
    state: str = "queued"          # queued | running | done | failed | cancelled
    generation: int = 0
    n_generations: int = 0
    best: float | None = None
    history: list[float] = field(default_factory=list)
    result: str | None = None      # calibration id when done
    error: str | None = None
    created: str = field(default_factory=lambda: _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"))
    cancel: bool = False
    version: int = 0               # bumped on every change (the event stream waits on it)

    def snapshot(self, since: int = 0) -> dict[str, Any]:
        """JSON view; ``history`` from index ``since`` on (the whole history by default)."""
        return {"id": self.id, "state": self.state, "generation": self.generation,
                "n_generations": self.n_generations, "best": self.best,
                "history_from": since, "history": self.history[since:], "result": self.result,
                "error": self.error, "created": self.created,
                "model": self.request.get("model"), "optimizer": self.request.get("optimizer")}

    @property
    def finished(self) -> bool:
        return self.state in ("done", "failed", "cancelled")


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
    """

    def __init__(self, max_workers: int = 2, max_pending: int = 8, keep: int = 100):
        self._pool = ThreadPoolExecutor(max_workers=max_workers, thread_name_prefix="eyetohand-job")
        self._jobs: dict[str, Job] = {}
        self._lock = threading.Lock()
        self.changed = threading.Condition(self._lock)
        self.max_pending = max_pending
        self.keep = keep

    def submit(self, request: dict[str, Any], work: Callable[[Job, Callable[[int, int, float], None]], str]) -> Job:
        with self._lock:
            pending = sum(1 for j in self._jobs.values() if not j.finished)
            if pending >= self.max_pending:
                raise TooManyJobs(f"{pending} jobs are queued or running; wait for one to finish")
            job = Job(id=secrets.token_hex(6), request=request)
            self._jobs[job.id] = job
            self._forget_old()
        self._pool.submit(self._run, job, work)
        return job

    def get(self, jid: str) -> Job | None:
        return self._jobs.get(jid)

    def list(self) -> list[Job]:
        return list(reversed(list(self._jobs.values())))      # newest first (insertion order)

    def cancel(self, jid: str) -> Job | None:
        job = self._jobs.get(jid)
        if job is not None and not job.finished:
            with self._lock:
                job.cancel = True
                if job.state == "queued":
                    job.state = "cancelled"
                self._bump(job)
        return job

    def shutdown(self) -> None:
        for j in list(self._jobs.values()):
            j.cancel = True
        self._pool.shutdown(wait=False, cancel_futures=True)

    # ----------------------------------------------------------------- worker
    def _run(self, job: Job, work: Callable[..., str]) -> None:
        with self._lock:
            if job.cancel:
                job.state = "cancelled"
                self._bump(job)
                return
            job.state = "running"
            self._bump(job)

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
        except EyetohandError as exc:
            state, error, cid = "failed", str(exc), None
        except Exception as exc:  # a bug: keep the service up, report it on the job
            state, error, cid = "failed", f"internal error: {type(exc).__name__}: {exc}", None
        else:
            state, error = "done", None
        with self._lock:
            job.state, job.error, job.result = state, error, cid
            self._bump(job)

    def _bump(self, job: Job) -> None:
        job.version += 1
        self.changed.notify_all()

    def _forget_old(self) -> None:
        done = [j for j in self._jobs.values() if j.finished]
        for j in sorted(done, key=lambda j: j.created)[:max(0, len(done) - self.keep)]:
            del self._jobs[j.id]
