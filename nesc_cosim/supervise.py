"""Run a scenario in a supervised child process.

An FMU that calls abort() or crashes takes its host process down; so the
simulation (and the NE solver, and the tuning probes) runs in a forked child,
and the trace lives in a shared mapping that the parent owns: a ring of rows that
the parent drains as they come and hands on (to the recording, streamed to
disk, and to the summary), so that memory does not grow with the run. Whatever
happens to the child, the parent still holds every row recorded up to that
moment, plus a breadcrumb (the step and the FMI call in progress) that names
the instance, the function and the time of a crash.

The child dies with its parent (PR_SET_PDEATHSIG): a killed CLI never leaves a
simulation running. SIGTERM and SIGHUP on the parent are passed on to the child,
which sets its own handlers for SIGINT, SIGTERM and SIGHUP whatever it inherited
(a run started from a script in the background inherits SIGINT ignored): the
first one interrupts it, cleanly, at its true time, and the message names it. A
child that has not stopped GRACE seconds after the signal (a hung FMU call) is
killed; the parent keeps the rows, reaps the child and ends with 128 + signal.
"""

from __future__ import annotations

import ctypes
import multiprocessing as mp
import os
import signal
import time as _time

from .master import PHASE_INIT, Ensemble, Result, Trace, crumb_call, n_rows
from . import plant
from .plant import function_names
from .scenario import Scenario

GRACE = float(os.environ.get("NESC_COSIM_GRACE", "10"))   # s from a stopping signal to SIGKILL of a child
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
_got = [0]       # the child: the first stopping signal it received


def _child_signal(signum, frame):  # noqa: ANN001 - a signal handler
    """The child's handler of SIGINT, SIGTERM and SIGHUP: the first interrupts (as Ctrl-C does);
    those after it (a group's SIGTERM and the parent's forwarded one) change nothing."""
    if not _got[0]:
        _got[0] = signum
        raise KeyboardInterrupt


def _by(signum: int) -> str:
    return "the user" if signum in (0, signal.SIGINT) else signal.Signals(signum).name
RING_BYTES = 2 << 20   # the shared ring of trace rows: about this size, whatever the run's length


def _die_with_parent(parent: int) -> None:
    """Linux: the kernel sends SIGKILL to this process when its parent ends."""
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)   # PR_SET_PDEATHSIG
    except (OSError, AttributeError):   # pragma: no cover - not Linux
        pass
    if os.getppid() != parent:          # the parent died before the call above
        os._exit(1)


def _solve(sc: Scenario, trace: Trace):
    """(the NE as a tuple or None, a line about it, the solution or None), in this (child) process."""
    from . import nash

    try:
        sol = nash.solve(sc, header=trace.header)
    except nash.NashError as exc:
        return None, f"NE: not known, and the solver found none: {exc}", None
    return tuple(float(v) for v in sol.u), sol.describe(sc.agent_names), sol


def _child(sc: Scenario, trace: Trace, conn, engine: str, mode: str, parent: int) -> None:
    """The forked child: ``trace`` views the parent's shared mapping (inherited, not copied).
    mode "run": solve for the NE first when the scenario gives none, then simulate;
    mode "nash": only solve."""
    import dataclasses
    import faulthandler

    faulthandler.disable()  # a crashing FMU is reported by the parent, not dumped here
    _got[0] = 0
    for sig in STOP_SIGNALS:    # set here, whatever the dispositions inherited (SIG_IGN from a script)
        signal.signal(sig, _child_signal)
    _die_with_parent(parent)
    ens = None
    try:
        ne, note, sol = sc.nash, "", None
        result = None
        try:
            if mode == "nash" or sc.nash is None:
                if mode == "run":        # the parent's bar says so, however soon the solve ends
                    conn.send(("solving",))
                ne, note, sol = _solve(sc, trace)
            if mode == "nash":
                conn.send((None, ne, note, sol))
                return
            if mode == "tune":
                from . import advice

                probes = advice.probe(dataclasses.replace(sc, nash=ne), header=trace.header)
                conn.send((None, ne, note, probes))
                return
            conn.send(("start", ne, note))      # the parent opens its recording with the NE known
            trace.header[2] = PHASE_INIT
            ens = Ensemble([dataclasses.replace(sc, nash=ne)], engine=engine)
            result = ens.run(trace)
        except KeyboardInterrupt:
            if result is None:
                where = ("while the NE solver evaluated the plants" if int(trace.header[3]) == 1 else
                         "while loading the FMUs" if int(trace.header[2]) == PHASE_INIT else "before the run started")
                result = Result("interrupted", f"interrupted by the user {where}", time=sc.start_time)
        except Exception as exc:  # noqa: BLE001 - report every failure to the parent as a message
            result = Result("failed", str(exc) if str(exc) else repr(exc))
        signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)   # no interruption of the report itself
        if result.status == "interrupted" and _got[0] not in (0, signal.SIGINT):
            result.message = result.message.replace("by the user", f"by {_by(_got[0])}", 1)
        conn.send((result, ne, note, None))
    finally:
        signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
        if ens is not None:
            ens.close()
        from . import plant

        plant.release_own()   # the FMUs this child extracted (it ends without atexit)


def _place(sc: Scenario, trace: Trace) -> tuple[str | None, str, str]:
    """Where the child is, from its breadcrumb: (instance or None, FMI function, "at t = ..." or
    the phase)."""
    step, crumb = int(trace.header[1]), int(trace.header[2])
    t = sc.start_time + step * sc.step
    if int(trace.header[3]) == 1 and crumb >= 0:     # nash.SOLVING: the solver's own instances, scenario order
        f = sc.fmus[crumb // 3]
        return f.name, function_names(f.fmi, f.kind)[crumb % 3], "while the NE solver evaluated the plants " \
                                                                   "(before the run started)"
    if crumb == PHASE_INIT:
        return None, "", "while instantiating and initialising the FMUs"
    if crumb < 0:
        return None, "", f"at t = {t:g} s, outside any FMI call"
    f, _, fn = crumb_call(sc, crumb)
    return f.name, fn, f"at t = {t:g} s"


def crash_message(sc: Scenario, trace: Trace, exitcode: int | None) -> str:
    how = (f"was killed by signal {signal.Signals(-exitcode).name}" if exitcode is not None and exitcode < 0
           else f"exited with code {exitcode}")
    inst, fn, where = _place(sc, trace)
    if inst is None:
        return f"the simulation process {how} {where}"
    if int(trace.header[3]) == 1:
        return f"FMU instance '{inst}': the process {how} in {fn} {where}"
    return f"FMU instance '{inst}': the simulation process {how} in {fn} {where}"


def hung_message(sc: Scenario, trace: Trace) -> str:
    inst, fn, where = _place(sc, trace)
    what = f"FMU instance '{inst}' hung in {fn}" if inst is not None else "the FMUs hung"
    return (f"{what} {where}: no return within run.call_timeout = {sc.call_timeout:g} s, so its process was "
            "killed")


def run(sc: Scenario, *, progress: bool = True, engine: str = "auto", on_start=None, on_rows=None,
        capacity: int | None = None, on_spawn=None) -> tuple[Result, Scenario, str]:
    """Run one scenario (K = 1) in a child process, which first solves for the NE when the scenario
    gives none. ``on_start(sc_with_ne, note)`` is called once the NE is known, ``on_rows(t, data, recorded)``
    with the rows as they come. Returns the result, the scenario with its NE, and a line about it."""
    import dataclasses

    result, ne, note = _supervised(sc, progress, engine, "run", on_start, on_rows, capacity, on_spawn)
    return result, (dataclasses.replace(sc, nash=ne) if ne is not None else sc), note


def run_whole(sc: Scenario, *, progress: bool = True, engine: str = "auto") -> tuple[Result, Trace, Scenario, str]:
    """As run(), keeping the whole trace (tests and figures: short runs)."""
    rows = []

    def keep(t, data, rec):
        rows.append((t, data, rec))

    result, sc2, note = run(sc, progress=progress, engine=engine, on_rows=keep)
    total = sum(len(t) for t, _, _ in rows)
    trace = Trace(max(total, 1), 1, len(sc.agents), R=len(sc.record.variables))
    a = 0
    for t, data, rec in rows:
        trace.t[a: a + len(t)] = t
        trace.data[a: a + len(t)] = data
        trace.vars[a: a + len(t)] = rec
        a += len(t)
    trace.header[0] = total
    return result, trace, sc2, note


def solve(sc: Scenario, progress: bool = False):
    """The NE solver in a child process: (solution or None, why not, whether the process died)."""
    got, _, note = _supervised(sc, progress, "auto", "nash")
    if isinstance(got, Result):
        return None, got.message, True
    return got, note, False


def tune(sc: Scenario, progress: bool = False):
    """Probe the plants for tuning advice in a child process: (probes or None, NE line, error or "")."""
    got, ne, note = _supervised(sc, progress, "auto", "tune")
    if isinstance(got, Result):
        return None, note, got.message
    return got, note, ""


def _supervised(sc: Scenario, progress: bool, engine: str, mode: str, on_start=None, on_rows=None,
                capacity: int | None = None, on_spawn=None):
    import mmap

    rows, n, R = n_rows(sc), len(sc.agents), len(sc.record.variables)
    cap = min(rows, capacity or max(64, RING_BYTES // (8 * (1 + n * 5 + R))))
    # an anonymous shared mapping, inherited by the forked child: no name in /dev/shm (nothing left
    # there by a killed run, no SIGBUS from a small or full /dev/shm, no resource tracker process
    # left a zombie), its pages touched here, so that a shortage shows now and not mid-run
    try:
        shm = mmap.mmap(-1, Trace.nbytes(cap, 1, n, R))
        shm.write(bytes(len(shm)))
        shm.seek(0)
    except (OSError, ValueError) as exc:
        return Result("failed", f"cannot create the shared trace of the run ({exc}; out of memory?)"), sc.nash, ""
    try:
        shared = Trace(rows, 1, n, shm, capacity=cap, R=R)
        ctx = mp.get_context("fork")
        recv, send = ctx.Pipe(duplex=False)
        proc = ctx.Process(target=_child, args=(sc, shared, send, engine, mode, os.getpid()), daemon=True)
        with _forwarding(proc):
            proc.start()
            send.close()
            try:
                if on_spawn is not None:   # the parent's own preparation overlaps the child's start
                    on_spawn()
                got = _wait(sc, proc, recv, shared, progress, on_start, on_rows, expect_start=mode == "run",
                            what="probing the plants" if mode == "tune" else "solving the NE from the FMUs")
            except BaseException:
                if proc.is_alive():         # the parent's own failure (its recording, say): the child ends too
                    proc.kill()
                proc.join()
                raise
        del shared
        if isinstance(got, Result):          # the child died: no NE came back
            return got, sc.nash, ""
        result, ne, note, sol = got
        return (sol if mode in ("nash", "tune") else result), ne, note
    finally:
        try:
            shm.close()
        except BufferError:   # views still held by a propagating exception's frames: freed at exit
            pass


class _forwarding:
    """SIGTERM and SIGHUP on the parent: the same signal goes to the child, which stops as by
    Ctrl-C, and the parent finishes what it holds; ``signalled`` tells which signal came and
    ``when`` when (the grace before SIGKILL runs from there); a second signal kills at once."""

    signalled = 0
    when = 0.0

    def __init__(self, proc):
        self.proc, self.old = proc, {}
        _forwarding.signalled, _forwarding.when = 0, 0.0

    def _handler(self, signum, frame):  # noqa: ANN001 - a signal handler
        again = _forwarding.signalled != 0
        _forwarding.signalled = signum
        _forwarding.when = _forwarding.when or _time.monotonic()
        if self.proc.pid:
            try:
                os.kill(self.proc.pid, signal.SIGKILL if again else signum)
            except ProcessLookupError:
                pass

    def __enter__(self):
        for sig in (signal.SIGTERM, signal.SIGHUP):
            try:
                self.old[sig] = signal.signal(sig, self._handler)
            except ValueError:   # not the main thread: leave the signals alone
                pass
        return self

    def __exit__(self, *exc):
        for sig, h in self.old.items():
            signal.signal(sig, h)
        return False


def _drain(trace: Trace, on_rows) -> int:
    """Hand on the rows the child has written since the last call, and free their places;
    returns how many."""
    w = int(trace.header[0])
    a = int(trace.header[4])
    start = a
    while a < w:
        b = min(w, a + trace.capacity)
        t, data, rec = trace.take(a, b)
        if on_rows is not None:
            on_rows(t, data, rec)
        a = b
        trace.header[4] = a
    return a - start


def _wait(sc: Scenario, proc, recv, trace: Trace, progress: bool, on_start=None, on_rows=None,
          expect_start: bool = False, what: str = "solving the NE from the FMUs"):
    """Wait for the child's result, handing on its rows as they come. A run's child sends its NE
    ("start") before its first row; rows are handed on only after on_start has seen it."""
    started = not expect_start
    bar = None
    if progress:
        import sys

        from tqdm import tqdm

        every = 0.5 if sys.stderr.isatty() else 30.0
        if expect_start:
            bar = tqdm(total=round(sc.stop_time - sc.start_time, 9), unit="sim s", desc=sc.title, leave=False,
                       mininterval=every,
                       bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.0f}/{total:.0f} sim s [{elapsed}<{remaining}]")
        else:        # the solver or tune's probes alone: what it does and for how long
            bar = tqdm(total=None, desc=f"{sc.title}: {what}", leave=False, mininterval=every,
                       bar_format="{desc} [{elapsed}]")
    result = None
    interrupted_at = None
    killed = False
    hung = None
    watch = [None, 0.0]        # the watchdog: the last (step, crumb, solver calls) seen, and since when
    solving = False            # the bar says so while the child solves for the NE

    def take(msg):
        """The child's NE message opens the parent's outputs ("solving" before it: the bar says so);
        anything else is the result."""
        nonlocal started, solving
        if isinstance(msg, tuple) and msg == ("solving",):
            if bar is not None and expect_start and not started and not solving:
                solving = True
                bar.set_description_str(f"{sc.title}: {what}")
            return None
        if isinstance(msg, tuple) and msg and msg[0] == "start":
            started = True
            if bar is not None:          # the run starts now: its clock too (the solve had its own line)
                bar.set_description_str(sc.title, refresh=False)
                bar.reset(total=bar.total)
            if on_start is not None:
                import dataclasses

                on_start(dataclasses.replace(sc, nash=msg[1]) if msg[1] is not None else sc, msg[2])
            return None
        return msg

    try:
        while result is None:
            try:
                busy = _drain(trace, on_rows) > 0 if started else False   # rows coming: look again soon
                if recv.poll(0.005 if busy else 0.1):
                    result = take(recv.recv())
                    continue
                if not proc.is_alive():
                    while result is None and recv.poll(0.05):
                        result = take(recv.recv())
                    break
                if bar is not None and expect_start:
                    if not started and int(trace.header[3]) == 1 and not solving:     # nash.SOLVING
                        solving = True
                        bar.set_description_str(f"{sc.title}: {what}")
                    n = round(int(trace.header[1]) * sc.step, 9)
                    if started and n != bar.n:
                        bar.update(n - bar.n)     # at most every mininterval (30 s into a log file)
                elif bar is not None:
                    bar.update(0)                 # the elapsed time, at most every mininterval
            except KeyboardInterrupt:
                # the child got the same SIGINT (or is sent one: it may be in another process group)
                if interrupted_at is None and proc.pid:
                    try:
                        os.kill(proc.pid, signal.SIGINT)
                    except ProcessLookupError:
                        pass
                interrupted_at = interrupted_at or _time.monotonic()
            except EOFError:
                break
            now = _time.monotonic()
            since = interrupted_at or _forwarding.when
            if since and now - since > GRACE and proc.is_alive():
                killed = True                # it did not stop in time (a hung FMU call): force it
                proc.kill()
            if sc.call_timeout and hung is None:
                h = trace.header
                key = (int(h[1]), int(h[2]), int(h[6]))
                if key != watch[0]:
                    watch[:] = [key, now]
                elif (key[1] >= 0 or key[1] == PHASE_INIT) and now - watch[1] > sc.call_timeout and proc.is_alive():
                    hung = hung_message(sc, trace)   # one FMU call (or the loading) made no progress
                    proc.kill()
        proc.join(timeout=GRACE)
        if proc.is_alive():
            proc.kill()
            killed = True
        proc.join()                          # reaped: no zombie left behind
        plant.reclaim_orphans()              # the FMU folders of a child that was killed
        if started:
            _drain(trace, on_rows)
    finally:
        if bar is not None:
            bar.close()
    if result is None:
        t = sc.start_time + int(trace.header[1]) * sc.step
        if hung is not None:
            return Result("failed", hung, steps=int(trace.header[1]), time=t)
        if killed:
            by = _by(_forwarding.signalled if _forwarding.when else signal.SIGINT)
            return Result("interrupted", f"interrupted by {by}: the simulation did not stop within {GRACE:g} s "
                                         f"and was killed at t = {t:g} s", steps=int(trace.header[1]), time=t)
        result = Result("failed", crash_message(sc, trace, proc.exitcode), steps=int(trace.header[1]), time=t)
    return result
