"""Draw the figures in two worker processes that share one import of matplotlib.

matplotlib costs about 0.3 s to import and about 0.6 s of CPU to draw the seven figures,
more than the simulation itself. :class:`Renderer` forks one worker when the command
starts; it imports matplotlib while the parent simulates and then forks the second drawer,
which inherits the import instead of paying for it again (the machine this runs on may have
two cores, so CPU spent twice is time lost). The parent submits figures as soon as their
data exist (Figures 3-8 after the first pass, lyapunov.png after V) and collects the file
names at the end. Where fork is unavailable the figures are drawn in-process by
:meth:`Renderer.wait`.

Each drawer reads jobs from its own pipe and answers on its own pipe; a job is written by a
short-lived thread, so the parent never blocks on a drawer that is still importing. Every
drawer holds the write end of one more pipe until it exits: its end of file tells the
parent that no drawer can touch the output folder any more.
"""

from __future__ import annotations

import contextlib
import os
import pickle
import select
import signal
import struct
import sys
import threading
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ssmr_codegen.report.series import FigureData

#: drawing jobs go to the drawer with less to draw; these are the first pass's figures of
#: each, balanced by drawing time (fig5 has three axes); lyapunov.png goes to the second
SPLIT = (
    frozenset(
        {
            "fig5_pose.png",
            "fig6_path.png",
            "fig3_velocity.png",
            "fig9_torque_commanded.png",
            "fig11_contact.png",
        }
    ),
    frozenset(
        {
            "fig4_angular_velocity.png",
            "fig7_torque.png",
            "fig8_sliding_surface.png",
            "fig10_measurement.png",
        }
    ),
)
LYAPUNOV = frozenset({"lyapunov.png"})
#: drawer that draws lyapunov.png (it has less to draw from the first pass)
LYAPUNOV_DRAWER = 1
#: seconds close() waits for the drawers to exit before it gives up on them
EXIT_TIMEOUT_S = 10.0
#: seconds close() gives idle drawers to exit by themselves before it stops them
QUIT_TIMEOUT_S = 1.0
_INT64 = struct.Struct("<q")
_STOP = {signal.SIGINT, signal.SIGTERM}


class FigureWorkerError(RuntimeError):
    """A figure worker died (killed, out of memory) or failed to draw: no figures."""


@dataclass
class _Drawer:
    """The parent's ends of one drawer's pipes."""

    jobs: int  # write end
    answers: int  # read end
    senders: list[threading.Thread] = field(default_factory=list)


def _send(
    fd: int, payload: bytes, errors: list[BaseException], after: threading.Thread | None
) -> None:
    if after is not None:  # one job after the other on a pipe
        after.join()
    try:
        view = memoryview(payload)
        while view:
            view = view[os.write(fd, view) :]
    except OSError as exc:  # the drawer died; wait() reports it
        errors.append(exc)


def _message(payload: bytes) -> bytes:
    return _INT64.pack(len(payload)) + payload


def _read_message(fd: int) -> Any:
    """One length-prefixed pickle from ``fd``; None at end of file."""
    head = _read_exactly(fd, _INT64.size)
    if head is None:
        return None
    body = _read_exactly(fd, _INT64.unpack(head)[0])
    return None if body is None else pickle.loads(body)


def _read_exactly(fd: int, n: int) -> bytes | None:
    parts, left = [], n
    while left:
        chunk = os.read(fd, left)
        if not chunk:
            return None
        parts.append(chunk)
        left -= len(chunk)
    return b"".join(parts)


def _write_message(fd: int, obj: Any) -> None:
    data = _message(pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL))
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view) :]


def _serve(jobs: int, answers: int, failed: str | None = None) -> None:
    """A drawer's loop: draw each job, answer with its files (or the error), until EOF."""
    while True:
        job = _read_message(jobs)
        if job is None:
            return
        key, d, out, only = job
        if failed is not None:  # matplotlib did not import: say so for every job
            _write_message(answers, (key, [], failed))
            continue
        try:
            from ssmr_codegen.report.figures import write_figures

            files = [str(p) for p in write_figures(d, Path(out), only)]
            _write_message(answers, (key, files, None))
        except Exception:  # reported to the parent, which raises it
            _write_message(answers, (key, [], traceback.format_exc(limit=8)))


def _worker(own: tuple[int, int], other: tuple[int, int], pid_w: int) -> None:
    """The first drawer: import matplotlib, fork the second drawer, serve."""
    try:
        import ssmr_codegen.report.figures  # noqa: F401  (shared with the second drawer)
    except Exception:
        for fd in other:
            os.close(fd)
        _serve(*own, failed=traceback.format_exc(limit=8))
        return
    # SIGTERM waits until the parent can learn the second drawer's pid, so that it can
    # always stop both
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM})
    pid = os.fork()
    if pid == 0:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGTERM})
        os.close(pid_w)
        for fd in own:
            os.close(fd)
        _serve(*other)
        return
    os.write(pid_w, _INT64.pack(pid))
    os.close(pid_w)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGTERM})
    for fd in other:
        os.close(fd)
    _serve(*own)
    with contextlib.suppress(ChildProcessError):
        os.waitpid(pid, 0)


class Renderer:
    """``Renderer()`` as early as possible; ``submit(d, folder, names)`` when data exist;
    ``wait()`` for the files; ``close()`` always (it stops the drawers)."""

    def __init__(self) -> None:
        self.jobs: list[tuple[int, FigureData, Path, frozenset[str]]] = []  # in-process
        self.drawers: list[_Drawer] = []
        self.pending: dict[int, int] = {}  # job key -> drawer
        self.submitted = self.answered = 0
        self.files: list[Path] = []
        self.errors: list[BaseException] = []
        self.worker_pid: int | None = None
        self.second_pid: int | None = None
        self.pid_r = self.alive_r = -1
        if sys.platform == "win32" or not hasattr(os, "fork"):  # pragma: no cover
            return
        pipes = [(os.pipe(), os.pipe()) for _ in SPLIT]  # (jobs, answers) per drawer
        pid_r, pid_w = os.pipe()
        alive_r, alive_w = os.pipe()
        # a signal that arrives before the worker has set its own handlers would run the
        # parent's (or be lost when they are replaced): it waits until they are set
        mask = signal.pthread_sigmask(signal.SIG_BLOCK, _STOP)
        pid = os.fork()
        if pid == 0:  # pragma: no cover  (the drawers; coverage does not follow forks)
            code = 0
            try:
                # the parent handles Ctrl-C and SIGTERM, and then stops the drawers
                signal.signal(signal.SIGINT, signal.SIG_IGN)
                signal.signal(signal.SIGTERM, signal.SIG_DFL)
                signal.pthread_sigmask(signal.SIG_SETMASK, mask)
                os.close(pid_r)
                os.close(alive_r)
                for (_, jw), (ar, _) in pipes:
                    os.close(jw)
                    os.close(ar)
                _worker((pipes[0][0][0], pipes[0][1][1]), (pipes[1][0][0], pipes[1][1][1]), pid_w)
            except BaseException:  # the parent reports a drawer that stopped
                code = 1
            finally:
                # never return into the parent's code (its finally blocks, its atexit)
                os._exit(code)
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        self.worker_pid = pid
        os.close(pid_w)
        os.close(alive_w)
        self.pid_r, self.alive_r = pid_r, alive_r
        for (jr, jw), (ar, aw) in pipes:
            os.close(jr)
            os.close(aw)
            self.drawers.append(_Drawer(jw, ar))

    def submit(self, d: FigureData, out: Path, only: frozenset[str], drawer: int = 0) -> None:
        """Draw the figures named in ``only`` from ``d`` into ``out`` (returns at once)."""
        key = self.submitted
        self.submitted += 1
        if not self.drawers:
            self.jobs.append((key, d, out, only))
            return
        payload = _message(pickle.dumps((key, d, str(out), only), pickle.HIGHEST_PROTOCOL))
        target = self.drawers[drawer]
        # a thread per job: the pipe holds 64 kB and the drawer may still be importing
        after = target.senders[-1] if target.senders else None
        sender = threading.Thread(
            target=_send, args=(target.jobs, payload, self.errors, after), daemon=True
        )
        sender.start()
        target.senders.append(sender)
        self.pending[key] = drawer

    def wait(self) -> list[Path]:
        """The files of every submitted job, sorted; raises FigureWorkerError if one failed."""
        if self.jobs:  # no fork: drawn here
            from ssmr_codegen.report.figures import write_figures

            for _, d, out, only in self.jobs:
                self.files += write_figures(d, out, only)
            self.jobs = []
        while self.pending:
            drawer = self.drawers[next(iter(self.pending.values()))]
            answer = _read_message(drawer.answers)
            if answer is None:
                why = f" ({self.errors[0]})" if self.errors else ""
                raise FigureWorkerError(f"a figure worker stopped before it drew its figures{why}")
            key, files, error = answer
            if error is not None:
                last = str(error).strip().splitlines()[-1:] or ["?"]
                raise FigureWorkerError(f"drawing the figures failed ({last[0]})")
            self.pending.pop(key, None)
            self.answered += 1
            self.files += [Path(f) for f in files]
        return sorted(self.files)

    def close(self) -> None:
        """Stop the drawers (idle after wait(); an interrupted run must not wait for them)
        and return when none of them can write into the output folder any more."""
        if self.worker_pid is None:
            return
        if self.answered and not self.pending:
            # all drawn: at the end of their pipes the drawers exit by themselves, the worker
            # after waiting for the second one (whose CPU time then counts as this run's)
            for dr in self.drawers:
                if not any(t.is_alive() for t in dr.senders):
                    os.close(dr.jobs)
                    dr.jobs = -1
            select.select([self.alive_r], [], [], QUIT_TIMEOUT_S)
        _kill(self.worker_pid)
        _reap(self.worker_pid)
        self.worker_pid = None
        # the worker is gone; its pipe holds the second drawer's pid if it forked one
        os.set_blocking(self.pid_r, False)
        try:
            head = os.read(self.pid_r, _INT64.size)
        except BlockingIOError:
            head = b""
        if len(head) == _INT64.size:
            self.second_pid = _INT64.unpack(head)[0]
            _kill(self.second_pid)
        # end of file once every drawer has exited (each holds the write end until then)
        gone = bool(select.select([self.alive_r], [], [], EXIT_TIMEOUT_S)[0])
        # a sender still writing fails with EPIPE now; its descriptor is closed only after
        # it returned (a closed number could be reused by another file meanwhile)
        for dr in self.drawers:
            for sender in dr.senders:
                sender.join(EXIT_TIMEOUT_S if gone else 0.0)
            if dr.jobs >= 0 and not any(t.is_alive() for t in dr.senders):
                os.close(dr.jobs)
            os.close(dr.answers)
        os.close(self.pid_r)
        os.close(self.alive_r)
        self.drawers = []


def _reap(pid: int) -> None:
    """Wait for a stopped child; SIGKILL it if it has not exited after EXIT_TIMEOUT_S."""
    deadline = time.monotonic() + EXIT_TIMEOUT_S
    while time.monotonic() < deadline:
        if os.waitpid(pid, os.WNOHANG)[0]:
            return
        time.sleep(0.002)
    with contextlib.suppress(ProcessLookupError):  # pragma: no cover  (a stuck drawer)
        os.kill(pid, signal.SIGKILL)
    os.waitpid(pid, 0)  # pragma: no cover


def _kill(pid: int) -> None:
    with contextlib.suppress(ProcessLookupError):  # already gone
        os.kill(pid, signal.SIGTERM)
