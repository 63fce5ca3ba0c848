"""Run a scenario in a supervised child process.

An FMU that calls abort() or crashes takes its host process down; so the
simulation runs in a forked child, and the trace lives in shared memory that
the parent owns. Whatever happens to the child, the parent still holds every
row recorded up to that moment, plus a breadcrumb (the step and the FMI call in
progress) that names the instance, the function and the time of a crash.
"""

from __future__ import annotations

import multiprocessing as mp
import signal
import time as _time
from multiprocessing import shared_memory

from .master import Ensemble, Result, Trace, n_rows
from .plant import function_names
from .scenario import Scenario

PHASE_INIT = -2  # breadcrumb while the FMUs are instantiated and initialised


def _solve(sc: Scenario, trace: Trace):
    """(the NE as a tuple or None, a line about it, the solution or None), in this (child) process."""
    from . import nash

    try:
        sol = nash.solve(sc, header=trace.header)
    except nash.NashError as exc:
        return None, f"NE: not known, and the solver found none: {exc}", None
    return tuple(float(v) for v in sol.u), sol.describe(sc.agent_names), sol


def _child(sc: Scenario, trace: Trace, conn, engine: str, mode: str) -> None:
    """The forked child: ``trace`` views the parent's shared mapping (inherited, not copied).
    mode "run": solve for the NE first when the scenario gives none, then simulate;
    mode "nash": only solve."""
    import dataclasses
    import faulthandler

    faulthandler.disable()  # a crashing FMU is reported by the parent, not dumped here
    ens = None
    try:
        ne, note, sol = sc.nash, "", None
        try:
            if mode == "nash" or sc.nash is None:
                ne, note, sol = _solve(sc, trace)
            if mode == "nash":
                conn.send((None, ne, note, sol))
                return
            if mode == "tune":
                from . import advice

                probes = advice.probe(dataclasses.replace(sc, nash=ne), header=trace.header)
                conn.send((None, ne, note, probes))
                return
            trace.header[2] = PHASE_INIT
            ens = Ensemble([dataclasses.replace(sc, nash=ne)], engine=engine)
            result = ens.run(trace)
        except KeyboardInterrupt:
            result = Result("interrupted", "interrupted by the user while loading the FMUs")
        except Exception as exc:  # noqa: BLE001 - report every failure to the parent as a message
            result = Result("failed", str(exc) if str(exc) else repr(exc))
        conn.send((result, ne, note, None))
    finally:
        if ens is not None:
            ens.close()


def crash_message(sc: Scenario, trace: Trace, exitcode: int | None) -> str:
    how = (f"was killed by signal {signal.Signals(-exitcode).name}" if exitcode is not None and exitcode < 0
           else f"exited with code {exitcode}")
    step, crumb = int(trace.header[1]), int(trace.header[2])
    t = sc.start_time + step * sc.step
    if int(trace.header[3]) == 1 and crumb >= 0:     # nash.SOLVING: the solver's own instances, scenario order
        f = sc.fmus[crumb // 3]
        fn = function_names(f.fmi, f.kind)[crumb % 3]
        return (f"FMU instance '{f.name}': the process {how} in {fn} while the NE solver evaluated the plants "
                "(before the run started)")
    if crumb == PHASE_INIT:
        return f"the simulation process {how} while instantiating and initialising the FMUs"
    if crumb < 0:
        return f"the simulation process {how} at t = {t:g} s, outside any FMI call"
    f = sc.fmus[sc.order[crumb // 3]] if sc.order else sc.fmus[crumb // 3]
    fn = function_names(f.fmi, f.kind)[crumb % 3]
    return f"FMU instance '{f.name}': the simulation process {how} in {fn} at t = {t:g} s"


def run(sc: Scenario, *, progress: bool = True, engine: str = "auto") -> tuple[Result, Trace, Scenario, str]:
    """Run one scenario (K = 1) in a child process, which first solves for the NE when the scenario
    gives none; returns the result, the trace, the scenario with its NE, and a line about the NE."""
    import dataclasses

    result, trace, ne, note = _supervised(sc, progress, engine, "run")
    return result, trace, (dataclasses.replace(sc, nash=ne) if ne is not None else sc), note


def solve(sc: Scenario):
    """The NE solver in a child process: (solution or None, why not, whether the process died)."""
    got, _, _, note = _supervised(sc, False, "auto", "nash")
    if isinstance(got, Result):
        return None, got.message, True
    return got, note, False


def tune(sc: Scenario):
    """Probe the plants for tuning advice in a child process: (probes or None, NE line, error or "")."""
    got, _, ne, note = _supervised(sc, False, "auto", "tune")
    if isinstance(got, Result):
        return None, note, got.message
    return got, note, ""


def _supervised(sc: Scenario, progress: bool, engine: str, mode: str):
    rows, n = n_rows(sc), len(sc.agents)
    size = Trace.nbytes(rows, 1, n)
    shm = shared_memory.SharedMemory(create=True, size=size)
    try:
        shared = Trace(rows, 1, n, shm.buf)
        shared.header[:] = 0
        ctx = mp.get_context("fork")
        recv, send = ctx.Pipe(duplex=False)
        proc = ctx.Process(target=_child, args=(sc, shared, send, engine, mode), daemon=True)
        proc.start()
        send.close()
        got = _wait(sc, proc, recv, shared, progress)
        local = Trace(rows, 1, n)
        local.buf[:] = shared.buf
        del shared
        if isinstance(got, Result):          # the child died: no NE came back
            return got, local, sc.nash, ""
        result, ne, note, sol = got
        return (sol if mode in ("nash", "tune") else result), local, ne, note
    finally:
        shm.close()
        shm.unlink()


def _wait(sc: Scenario, proc, recv, trace: Trace, progress: bool) -> Result:
    bar = None
    if progress:
        import sys

        from tqdm import tqdm

        bar = tqdm(total=round(sc.stop_time - sc.start_time, 9), unit="sim s", desc=sc.title, leave=False, mininterval=0.5 if sys.stderr.isatty() else 30.0,
                   bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.0f}/{total:.0f} sim s [{elapsed}<{remaining}]")
    result = None
    interrupted_at = None
    try:
        while result is None:
            try:
                if recv.poll(0.1):
                    result = recv.recv()
                    break
                if not proc.is_alive():
                    if recv.poll(0.05):
                        result = recv.recv()
                    break
                if bar is not None:
                    bar.n = round(int(trace.header[1]) * sc.step, 9)
                    bar.refresh()
            except KeyboardInterrupt:
                # the child got the same SIGINT and stops cleanly; give it time, then force it
                interrupted_at = interrupted_at or _time.monotonic()
                if _time.monotonic() - interrupted_at > 10:
                    proc.kill()
            except EOFError:
                break
            if interrupted_at and _time.monotonic() - interrupted_at > 10 and proc.is_alive():
                proc.kill()
        proc.join(timeout=10)
    finally:
        if bar is not None:
            bar.close()
    if result is None:
        result = Result("failed", crash_message(sc, trace, proc.exitcode), steps=int(trace.header[1]),
                        time=sc.start_time + int(trace.header[1]) * sc.step)
    return result
