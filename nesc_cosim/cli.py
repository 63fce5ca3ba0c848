"""``nesc-cosim``: headless runs of scenarios, checks, and the plant library.

Exit codes: 0 done; 1 the run failed (an FMU fault, a crash); 2 bad input (a
scenario, an FMU, a build); 3 the run did not converge to the NE (only with
``run --require-convergence``); 130 interrupted. Bad input is one line on stderr,
never a traceback.
"""

from __future__ import annotations

import argparse
import errno
import os
import sys
from pathlib import Path

# Our linear algebra is 4x4: OpenBLAS's worker threads only spin (about 0.05-0.1 s of CPU after
# numpy's import, every process). The CLI's processes start with one BLAS thread unless the user
# set OPENBLAS_NUM_THREADS; importing nesc_cosim as a library changes nothing.
if "numpy" not in sys.modules:
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from .scenario import ScenarioError, load, parse_set

EXIT_FAILED, EXIT_BAD_INPUT, EXIT_NOT_CONVERGED, EXIT_INTERRUPTED = 1, 2, 3, 130


def _fail(message: str, code: int) -> int:
    print(f"nesc-cosim: error: {message}", file=sys.stderr)
    return code


def _sets(args) -> list:
    sets = []
    for item in args.set or []:
        try:
            sets.append(parse_set(item))
        except ValueError as exc:
            raise ScenarioError(args.scenario, None, str(exc)) from None
    if getattr(args, "stop_time", None) is not None:
        sets.append(("run.stop_time", float(args.stop_time)))
    return sets


def default_output(sc) -> Path:
    return sc.record.path if sc.record.path is not None else Path("runs") / f"{Path(sc.file).stem}.rrd"


def cmd_run(args) -> int:
    from . import recording, summary, supervise

    sc = load(args.scenario, _sets(args))
    out = Path(args.out) if args.out else default_output(sc)
    try:
        recording.check_output(out)          # before anything runs
    except recording.RecordingError as exc:
        return _fail(f"{args.scenario}: {exc}", EXIT_BAD_INPUT)
    if out.suffix.lower() != ".rrd":
        return _fail(f"--out {out}: a recording is an .rrd file (rerun's format); run to an .rrd and then "
                     f"nesc-cosim export it --to {out.name}" if out.suffix else
                     f"--out {out}: name the recording's file, ending in .rrd", EXIT_BAD_INPUT)
    replacing = out.is_file() and out.stat().st_size > 0
    check_sizes(sc, out, args.in_process)
    live = None
    if args.spawn or args.connect or args.serve is not None:
        if sum(bool(x) for x in (args.spawn, args.connect, args.serve is not None)) > 1:
            return _fail("--spawn, --connect and --serve exclude each other: choose one", EXIT_BAD_INPUT)
        live = (recording.Live("spawn") if args.spawn else recording.Live("connect", args.connect) if args.connect
                else recording.Live("serve", args.serve or None))
        why = live.probe()
        if why:
            return _fail(why, EXIT_BAD_INPUT)
        if live.failed:      # no viewer there: one warning, and the run goes to its file alone
            print(f"nesc-cosim: warning: no live stream ({live.failed}); the recording file goes on", file=sys.stderr)
            live = None
    if args.in_process:
        from .master import Ensemble, Trace

        from .nash import with_nash

        sc, ne_note = with_nash(sc)
        ens = Ensemble([sc], engine=args.engine)
        try:
            trace = Trace.of(sc)
            result = ens.run(trace)
        finally:
            ens.close()
        summ = summary.summarize(sc, trace, result)
        writer = recording.Writer(out, sc, live=live)
        writer.add(trace.t[: trace.rows], trace.data[: trace.rows], trace.vars[: trace.rows])
    else:   # the NE solver (when needed) and the run in a supervised child; rows streamed to the recording
        state: dict = {}

        def on_start(sc_ne, note) -> None:
            state["sc"], state["note"] = sc_ne, note
            state["writer"] = recording.Writer(out, sc_ne, live=live)
            if live is not None and live.how == "serve":
                print(f"serving the run at {live.url} (open it with: rerun {live.url})", file=sys.stderr, flush=True)

        def on_rows(t, data, rec) -> None:
            if "writer" not in state:
                on_start(sc, "")
            state["writer"].add(t, data, rec)
            state["last_u"] = data[-1, 0, :, 0]

        def prepare() -> None:   # rerun's import (~0.5 s) while the child loads and steps the FMUs
            import rerun  # noqa: F401

        try:
            result, sc, ne_note = supervise.run(sc, progress=not args.no_progress, engine=args.engine,
                                                on_start=on_start, on_rows=on_rows, on_spawn=prepare)
        except recording.RecordingError as exc:
            return _fail(f"{args.scenario}: {exc}", EXIT_FAILED)
        if "writer" not in state:            # the child died before the run began
            on_start(sc, ne_note)
        writer = state["writer"]
        sc, ne_note = state["sc"], state["note"] or ne_note
        summ = summary.summarize(sc, None, result, last_u=state.get("last_u"))
    try:
        out = writer.finish(summ)
    except recording.RecordingError as exc:
        print(summ.table())
        return _fail(f"{args.scenario}: {exc}", EXIT_FAILED)
    print(summ.table())
    if ne_note:
        print(ne_note)
    # the path stands alone, whitespace after it, so that it can be copied (or split off) as it is
    notes = (["replaced the earlier recording there"] if replacing else []) \
        + ([live.describe()] if live is not None else [])
    print(f"recording: {out}" + (f" ({'; '.join(notes)})" if notes else ""))
    if writer.stopped:
        return _fail(f"{args.scenario}: the recording {out} is incomplete: {writer.stopped}", EXIT_FAILED)
    if result.status == "failed":
        return _fail(f"{args.scenario}: {result.message} (recorded up to t = {result.time:g} s in {out})",
                     EXIT_FAILED)
    if result.status == "interrupted":
        if supervise._forwarding.signalled:
            print(f"nesc-cosim: stopped by signal {signal_name(supervise._forwarding.signalled)}; "
                  f"recorded up to t = {result.time:g} s in {out}", file=sys.stderr)
            return 128 + supervise._forwarding.signalled
        print(f"nesc-cosim: {result.message}; recorded up to there in {out}", file=sys.stderr)
        return EXIT_INTERRUPTED
    if args.require_convergence and summ.verdict != summary.CONVERGED:
        return _fail(f"{args.scenario}: {summ.verdict} ({summ.verdict_reason})", EXIT_NOT_CONVERGED)
    return 0


def signal_name(signum: int) -> str:
    import signal

    return signal.Signals(signum).name


def cmd_nash(args) -> int:
    from . import supervise

    sc = load(args.scenario, _sets(args))
    # in a child process: an FMU that crashes is a message; a slow plant's solve shows its time on a terminal
    sol, note, _ = supervise.solve(sc, progress=sys.stderr.isatty())
    if sol is None:
        return _fail(f"{args.scenario}: {note}", EXIT_FAILED)
    print(sol.describe(sc.agent_names))
    if sc.nash is not None:
        known = [v for v in sc.nash]
        err = max(abs(a - b) for a, b in zip(sol.u, known) if a == a and b == b)
        print(f"the scenario's [nash] differs from the solution by at most {err:.3g}")
    return 0


def check_sizes(sc, out: Path | None, in_process: bool = False) -> None:
    """The recording's size against the free disk, and (runs in this process, which keep the whole
    trace) the trace's size against the machine's memory: a clear exit-2 message before running."""
    import os
    import shutil

    from .scenario import FIELDS, n_rows

    rows, n, R = n_rows(sc), len(sc.agents), len(sc.record.variables)
    disk = rows * (len(FIELDS) * n + R + 3) * 16.0          # what a recorded row costs, measured: ~16 B a value
    folder = (out.parent if out is not None else Path("runs"))
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    free = shutil.disk_usage(folder).free
    if disk > free:
        raise ScenarioError(sc.file, "record", f"the recording would take about {disk / 1e9:.3g} GB ({rows:,} rows) "
                                               f"and {folder} has {free / 1e9:.3g} GB free: set record.every or "
                                               "record.max_rows")
    if in_process:
        mem = rows * (n * len(FIELDS) + R) * 8.0
        avail = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        if mem > 0.5 * avail:
            raise ScenarioError(sc.file, "record", f"--in-process keeps the whole trace ({mem / 1e9:.3g} GB) in memory "
                                                   f"and {avail / 1e9:.3g} GB are available: run supervised (without "
                                                   "--in-process) or set record.every")


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}" if n == 1 else f"{n} {noun}s"


def cmd_check(args) -> int:
    from . import advice

    sc = load(args.scenario, _sets(args))
    check_sizes(sc, sc.record.path)
    print(f"{args.scenario}: ok: {_count(len(sc.fmus), 'FMU instance')}, {_count(len(sc.agents), 'agent')}, "
          f"{_count(len(sc.connections), 'connection')}, {_count(sc.n_steps, 'step')} of {sc.step:g} s, "
          f"recording every {_count(sc.record.every, 'step')}")
    for w in advice.static(sc).warnings:   # the rules that need no FMU; nesc-cosim tune probes the plants
        print(f"warning: {w}")
    return 0


def cmd_tune(args) -> int:
    from . import advice, supervise

    sc = load(args.scenario, _sets(args))
    probes, note, error = supervise.tune(sc, progress=sys.stderr.isatty())   # probed in a child process
    if probes is None:
        return _fail(f"{args.scenario}: {error}", EXIT_FAILED)
    if note:
        print(note)
    print(advice.with_probes(sc, probes).text())
    return 0


def fmu_problems(path: Path) -> list[str]:
    """What keeps an FMU from running here, without running any of it: fmpy's validation of the
    model description (schema, names, ModelStructure, start values, causality and variability,
    units) and this tool's checks (a readable archive with nothing outside its folder, FMI 2.0 or
    3.0, co-simulation or model exchange offered, a binary for this platform for each kind)."""
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu

    from .scenario import REAL_TYPES, _binary_check

    if not path.is_file():
        raise ScenarioError(path, None, "no such FMU file")
    try:
        out = [" ".join(str(p).split()) for p in validate_fmu(str(path))]
    except Exception as exc:  # noqa: BLE001 - fmpy raises many kinds for a broken archive
        return [f"not a readable FMU ({' '.join(str(exc).split())})"]
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as exc:  # noqa: BLE001
        return out + [f"cannot read the model description ({' '.join(str(exc).split())})"]
    if md.fmiVersion != "2.0" and not md.fmiVersion.startswith("3."):
        out.append(f"FMI {md.fmiVersion}: nesc-cosim runs FMI 2.0 and 3.0 FMUs")
        return out
    kinds = [k for k, iface in (("cs", md.coSimulation), ("me", md.modelExchange)) if iface is not None]
    if not kinds:
        out.append("offers neither co-simulation nor model exchange")
    for k in kinds:
        why = _binary_check(md, path, k)
        if why:
            out.append(why.replace(f"{path} ", "", 1))
    reals = [v for v in md.modelVariables if v.type in REAL_TYPES and not getattr(v, "dimensions", None)]
    if not any(v.causality == "output" for v in reals):
        out.append("has no scalar Real output: nothing an agent could measure")
    return out


def fmu_info(path: Path) -> str:
    """What a scenario can do with an FMU: its standard and kinds, and its variables by role."""
    from fmpy import read_model_description

    from .scenario import REAL_TYPES, _binary_check

    if not path.is_file():
        raise ScenarioError(path, None, "no such FMU file")
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as exc:  # noqa: BLE001 - fmpy raises many kinds; name the file
        raise ScenarioError(path, None, f"cannot read the model description: {exc}") from None
    kinds = [(k, i) for k, i in (("co-simulation", md.coSimulation), ("model exchange", md.modelExchange)) if i]
    rows = [f"{path}: {md.modelName} (FMI {md.fmiVersion}, generated by {md.generationTool or 'an unknown tool'})"]
    if md.description:
        rows.append(f"  {md.description}")
    for label, iface in kinds:
        why = _binary_check(md, path, "cs" if label == "co-simulation" else "me")
        caps = [c for c in ("canHandleVariableCommunicationStepSize", "canGetAndSetFMUState", "hasEventMode")
                if getattr(iface, c, False)]
        rows.append(f"  {label}: model identifier {iface.modelIdentifier}"
                    + (f"; {', '.join(caps)}" if caps else "") + (f"; cannot run here: {why}" if why else ""))
    rows.append(f"  continuous states: {len(md.derivatives)}; event indicators: {md.numberOfEventIndicators or 0}"
                + ("; run it with kind = \"me\" (the master integrates it)" if md.modelExchange and not md.coSimulation
                   else ""))
    feed = {u.variable.name: u.dependencies for u in md.outputs}
    groups = {"drives (inputs)": [], "measures / connects (outputs)": [], "parameters": [], "other": []}
    for v in md.modelVariables:
        key = {"input": "drives (inputs)", "output": "measures / connects (outputs)",
               "parameter": "parameters"}.get(v.causality, "other")
        start = "" if v.start is None else f" = {v.start}"
        notes = [v.variability or "", v.type]
        if getattr(v, "dimensions", None):
            notes.append("an array: not usable by agents or as a parameter here (scalars only)")
        elif v.causality in ("input", "output") and v.type not in REAL_TYPES:
            notes.append("not usable by agents (only Real/Float64)")
        if v.causality == "output":
            deps = feed.get(v.name)
            notes.append("feeds through from inputs" if deps is None or any(d.causality == "input" for d in deps)
                         else "no direct feedthrough")
        unit = f" [{v.unit}]" if getattr(v, "unit", None) else ""
        groups[key].append(f"    {v.name}{start}{unit}  (vr {v.valueReference}; {', '.join(n for n in notes if n)})"
                           + (f"  {v.description}" if v.description else ""))
    for key, lines in groups.items():
        if lines and key != "other":
            rows.append(f"  {key}:")
            rows += lines
    if groups["other"]:
        rows.append(f"  {len(groups['other'])} other variables (locals, independent, calculated parameters)")
    return "\n".join(rows)


def cmd_fmus(args) -> int:
    import os
    import shutil

    from . import fmu_build

    if args.action == "validate":
        if not args.names:
            raise ScenarioError("fmus validate", None, "name an .fmu file (nesc-cosim fmus validate FILE.fmu)")
        problems = [f"{name}: {p}" for name in args.names for p in fmu_problems(Path(name))]
        for line in problems:
            print(line)
        if not problems:
            print(f"{', '.join(args.names)}: valid (fmpy's checks of the model description and nesc-cosim's "
                  "of the archive, the standard, the kinds and the binaries)")
        return 1 if problems else 0
    if args.action == "info":
        if not args.names:
            raise ScenarioError("fmus info", None, "name an .fmu file (nesc-cosim fmus info FILE.fmu)")
        for name in args.names:
            p = Path(name)
            if not p.suffix == ".fmu" and name in fmu_build.list_models():
                p = fmu_build.build_fmu(name, fmi_version=args.fmi)
            print(fmu_info(p))
        return 0
    if args.library:
        os.environ["NESC_COSIM_FMUS"] = str(Path(args.library).resolve())
    build = {}
    for item in args.build or []:
        key, value = parse_set(item)
        build[key] = value
    names = args.names or fmu_build.list_models()
    for name in names:
        if args.action == "build":
            path = fmu_build.build_fmu(name, build if args.names else None, force=args.force, fmi_version=args.fmi)
            if args.into:
                Path(args.into).mkdir(parents=True, exist_ok=True)
                path = Path(shutil.copyfile(path, Path(args.into) / f"{name}.fmu"))
            print(f"{name}: {path}")
        else:
            print(fmu_build.describe(name, build if args.names else None))
    return 0


def _executor(args):
    """Local processes, or the Dask scheduler of --scheduler; a string says why not."""
    from . import sweep

    if args.scheduler:
        try:
            return sweep.DaskExecutor(args.scheduler)
        except Exception as exc:  # noqa: BLE001 - any failure to connect is the user's address
            return f"cannot reach the Dask scheduler {args.scheduler}: {type(exc).__name__}: {exc}"
    return sweep.LocalExecutor(args.workers)


def _close(executor) -> None:
    if hasattr(executor, "close"):
        try:
            executor.close()
        except Exception:  # noqa: BLE001 - a client whose scheduler is gone may fail to close
            pass


def _write_failed(exc: OSError, out: Path) -> str:
    """A sweep's or bench's output that could not be written (a full disk, a read-only folder):
    what was computed is in its chunks, and the same command resumes from them."""
    if exc.errno not in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EIO, errno.EROFS, errno.EACCES, errno.EPERM):
        raise exc
    where = exc.filename or out
    return (f"cannot write {where} ({exc.strerror}); the members stored before it are kept in {out}/: "
            "make room and run the same command again to resume")


def cmd_sweep(args) -> int:
    from . import sweep

    grid = None
    if args.grid:
        grid = []
        for item in args.grid:
            if "=" not in item:
                raise ScenarioError(args.scenario, None, f"--grid {item!r}: expected field.path=v1,v2,...")
            key, values = item.split("=", 1)
            grid.append((key.strip(), tuple(parse_set(f"v={v}")[1] for v in values.split(","))))
    out = Path(args.out) if args.out else Path("sweeps") / Path(args.scenario).stem
    spec = sweep.spec_from(args.scenario, sets=_sets(args), runs=args.runs, seed=args.seed, grid=grid,
                           chunk=args.chunk, quantity=args.quantity, window=args.window,
                           record_members=args.record_members,
                           out=str(out))
    executor = _executor(args)
    if isinstance(executor, str):
        return _fail(executor, EXIT_BAD_INPUT)
    try:
        result = sweep.run(spec, out, executor, progress=not args.no_progress, fresh=args.fresh,
                           retry_failed=args.retry_failed)
    except sweep.SweepIncomplete as exc:
        return _fail(f"{args.scenario}: {exc}", EXIT_FAILED)
    except OSError as exc:
        return _fail(f"{args.scenario}: {_write_failed(exc, out)}", EXIT_FAILED)
    finally:
        _close(executor)
    print(result.table())
    print(f"{spec.n_members} members ({result.resumed} resumed) on {executor.name} in {result.wall:.1f} s; "
          f"results in {out}/ (members.csv, histograms.csv, histograms.png, summary.rrd)")
    return EXIT_FAILED if any(p.failed for p in result.points) else 0


def cmd_bench(args) -> int:
    import time

    from . import bench, sweep

    spec = bench.load(args.spec, out=args.out, seeds=args.seeds, seed=args.seed)
    executor = _executor(args)
    if isinstance(executor, str):
        return _fail(executor, EXIT_BAD_INPUT)
    t0 = time.monotonic()
    try:
        result = bench.run(spec, executor, progress=not args.no_progress, fresh=args.fresh)
    except sweep.SweepIncomplete as exc:
        return _fail(f"{args.spec}: {exc}", EXIT_FAILED)
    except OSError as exc:
        return _fail(f"{args.spec}: {_write_failed(exc, Path(spec.out))}", EXIT_FAILED)
    finally:
        _close(executor)
    print(result.table())
    cells, n = result.totals()
    print(f"{cells} cells, {n} members ({result.resumed} resumed) on {executor.name} in "
          f"{time.monotonic() - t0:.1f} s; results in {spec.out}/ (" + ("tuned.csv, tuned.md, ranking.csv, ranking.md, " + ("horizon.csv, horizon.md, " if spec.tune[3] else "") if spec.tune else "steps.csv, steps.md, " if spec.steps
                                                     else "noise.csv, noise.md, " if spec.noise
                                                     else "delay.csv, delay.md, " if spec.delays else "")
          + "bench.csv, bench.md, members.csv, curves.csv, bench.png, summary.rrd, provenance.json, scenarios/)")
    return EXIT_FAILED if any(r.verdicts.get("failed") for r in result.cells) else 0


def cmd_schema(args) -> int:
    import json

    from . import declaration

    print(declaration.markdown() if args.markdown else json.dumps(declaration.json_schema(), indent=1))
    return 0


def cmd_export(args) -> int:
    from . import api

    src = Path(args.recording)
    if not src.is_file():
        return _fail(f"{src}: no such recording", EXIT_BAD_INPUT)
    if Path(args.to).suffix.lower() not in (".parquet", ".csv", ".mat"):
        return _fail(f"--to {args.to}: export writes .parquet, .csv or .mat files", EXIT_BAD_INPUT)
    with open(src, "rb") as fh:
        if fh.read(4) != b"RRF2":
            return _fail(f"{src}: not a rerun recording (a .rrd file that nesc-cosim run wrote)", EXIT_BAD_INPUT)
    try:
        paths = api.export_files(src, args.to)
    except ValueError as exc:         # a summary without tables, or one asked for a .mat
        return _fail(str(exc), EXIT_BAD_INPUT)
    if paths[1:] == [paths[0].with_name(paths[0].name + ".json")]:      # a run's trajectories
        print(f"{paths[0]} (and {paths[1].name}, the summary)")
    else:                             # a sweep's or bench's summary: its tables
        print(f"{paths[0]} (the {'tables' if len(paths) > 1 else 'table'} of {src}"
              + (f"; beside it {', '.join(p.name for p in paths[1:])}" if len(paths) > 1 else "") + ")")
    return 0


def cmd_figures(args) -> int:
    from . import figures

    paths = figures.make_all(Path(args.out), quick=args.quick, progress=not args.no_progress)
    for p in paths:
        print(p)
    return 0


def parser() -> argparse.ArgumentParser:
    from . import __version__

    p = argparse.ArgumentParser(prog="nesc-cosim", description="Co-simulation testbed for payoff-based Nash "
                                "equilibrium seeking (NESC) on FMU plants: runs, sweeps, figures, NE solver.")
    p.add_argument("--version", action="version", version=f"nesc-cosim {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run a scenario headless and write its rerun recording")
    r.add_argument("scenario")
    r.add_argument("--out", help="recording path (default: the scenario's record.path, or runs/<name>.rrd)")
    r.add_argument("--set", action="append", metavar="FIELD.PATH=VALUE", help="override a scenario field")
    r.add_argument("--stop-time", type=float, help="override run.stop_time")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.add_argument("--engine", choices=("auto", "compiled", "plain"), default="auto",
                   help="compiled C stepper (auto: when gcc is there) or the plain numpy path")
    r.add_argument("--require-convergence", action="store_true",
                   help="exit with code 3 unless the verdict is 'converged' (for CI gates)")
    r.add_argument("--in-process", action="store_true",
                   help="run in this process (faster start; an FMU that crashes takes the CLI down with it)")
    r.add_argument("--spawn", action="store_true", help="also stream the run live to a new rerun viewer")
    r.add_argument("--connect", metavar="ADDR",
                   help="also stream the run live to a running viewer or rerun gRPC server (HOST:PORT or a "
                        "rerun+http:// URL)")
    r.add_argument("--serve", nargs="?", const=0, type=int, metavar="PORT",
                   help="also serve the run live over gRPC on 127.0.0.1 while it runs (default: a free port, printed); "
                        "open it with: rerun rerun+http://127.0.0.1:PORT/proxy")
    r.set_defaults(func=cmd_run)
    bn = sub.add_parser("bench", help="a benchmark matrix: problems x algorithms x gains x seeds, with verdicts")
    bn.add_argument("spec", help="the bench spec (TOML), e.g. scenarios/bench/matrix.toml")
    bn.add_argument("--out", help="result folder (default: [bench] out, or bench/<spec name>)")
    bn.add_argument("--seeds", type=int, help="members per cell (default: [bench] seeds)")
    bn.add_argument("--seed", type=int, help="the seed every cell's seeds are drawn from (default: [bench] seed); "
                                             "another is a replicate of the whole table, in bench/<spec name>-seed<N>")
    bn.add_argument("--workers", type=int, help="local worker processes (default: all cores)")
    bn.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="run the chunks on this Dask scheduler")
    bn.add_argument("--fresh", action="store_true", help="ignore stored results")
    bn.add_argument("--no-progress", action="store_true")
    bn.set_defaults(func=cmd_bench)
    c = sub.add_parser("check", help="check a scenario without running it")
    c.add_argument("scenario")
    c.add_argument("--set", action="append", metavar="FIELD.PATH=VALUE")
    c.add_argument("--stop-time", type=float)
    c.set_defaults(func=cmd_check)
    tn = sub.add_parser("tune", help="probe the plants and warn, with numbers, where the settings violate "
                                     "the theory's assumptions; propose values that satisfy them")
    tn.add_argument("scenario")
    tn.add_argument("--set", action="append", metavar="FIELD.PATH=VALUE")
    tn.set_defaults(func=cmd_tune, stop_time=None)
    s = sub.add_parser("sweep", help="Monte Carlo sweep of a scenario over seeds and a grid of values")
    s.add_argument("scenario")
    s.add_argument("--runs", type=int, help="members per grid point (default: [sweep] runs, or 10)")
    s.add_argument("--grid", action="append", metavar="FIELD.PATH=V1,V2,...", help="a grid axis")
    s.add_argument("--seed", type=int, help="the sweep's seed (members' seeds derive from it)")
    s.add_argument("--chunk", type=int, help="members per lockstep ensemble (default 25)")
    s.add_argument("--quantity", help="the agent whose samples are histogrammed (default: the last agent)")
    s.add_argument("--window", type=float, help="analysis window, s (default: [sweep] window)")
    s.add_argument("--workers", type=int, help="local worker processes (default: all cores)")
    s.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="run the chunks on this Dask scheduler")
    s.add_argument("--out", help="result folder (default sweeps/<scenario>)")
    s.add_argument("--set", action="append", metavar="FIELD.PATH=VALUE", help="override a field for every member")
    s.add_argument("--stop-time", type=float)
    s.add_argument("--record-members", action="store_true", help="also write a recording per member (large)")
    s.add_argument("--fresh", action="store_true", help="discard results of an earlier run of this sweep")
    s.add_argument("--retry-failed", action="store_true", help="run again the members whose FMUs failed")
    s.add_argument("--no-progress", action="store_true")
    s.set_defaults(func=cmd_sweep)
    nsh = sub.add_parser("nash", help="solve the Nash equilibrium of a scenario's plants (full information)")
    nsh.add_argument("scenario")
    nsh.add_argument("--set", action="append", metavar="FIELD.PATH=VALUE")
    nsh.set_defaults(func=cmd_nash, stop_time=None)
    ex = sub.add_parser("export", help="a recording's trajectories as Parquet, CSV or MATLAB .mat, with its "
                                       "summary as JSON")
    ex.add_argument("recording")
    ex.add_argument("--to", required=True, metavar="FILE.{parquet,csv,mat}")
    ex.set_defaults(func=cmd_export)
    sch = sub.add_parser("schema", help="the scenario format's JSON Schema (for editors and validators), or "
                                        "its reference as markdown")
    sch.add_argument("--markdown", action="store_true", help="the reference tables README.md shows")
    sch.set_defaults(func=cmd_schema)
    fig = sub.add_parser("figures", help="the paper's Figures 1-4 as PNG files")
    fig.add_argument("--out", default="figures", help="folder for the PNG files (default figures/)")
    fig.add_argument("--quick", action="store_true", help="short runs and a small noise study (for a look)")
    fig.add_argument("--no-progress", action="store_true")
    fig.set_defaults(func=cmd_figures)
    f = sub.add_parser("fmus", help="build or list the plants of the FMU library; describe any FMU (info) or "
                                    "check it (validate)")
    f.add_argument("action", choices=("build", "list", "info", "validate"))
    f.add_argument("names", nargs="*", help="plants (default: all); for info, .fmu files or plants")
    f.add_argument("--fmi", type=int, choices=(2, 3), default=2, help="FMI version to build (default 2)")
    f.add_argument("--build", action="append", metavar="PARAM=N", help="build parameter, e.g. N=10")
    f.add_argument("--force", action="store_true", help="rebuild even when the cache is current")
    f.add_argument("--library", metavar="DIR", help="a plant library of your own (folders with model.toml, model.c)")
    f.add_argument("--into", metavar="DIR", help="also copy each built FMU to DIR/<name>.fmu")
    f.set_defaults(func=cmd_fmus)
    return p


def main(argv: list[str] | None = None) -> int:
    import signal

    # past a file-size limit a write fails (EFBIG) instead of killing the process: the recording
    # is then closed cleanly and the run reported
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    # a failed write of the recording, or a live viewer that went away, is reported here in one
    # line: rerun's own log lines about it would only repeat it, three or four times
    os.environ.setdefault("RUST_LOG", "warn,re_log_encoding=off,re_sdk::recording_stream=off,re_grpc_client=off")
    args = parser().parse_args(argv)
    try:
        return args.func(args)
    except ScenarioError as exc:
        return _fail(str(exc), EXIT_BAD_INPUT)
    except Exception as exc:  # noqa: BLE001 - a build error is bad input; anything else goes on up
        from .fmu_build import BuildError

        if isinstance(exc, BuildError):
            return _fail(str(exc), EXIT_BAD_INPUT)
        raise
    except KeyboardInterrupt:
        return _fail("interrupted", EXIT_INTERRUPTED)


class _NoPandas:
    """pyarrow imports pandas, where it is installed, at its first conversion of a numpy array
    (rerun's) to check for categoricals: 0.24 s of a 0.7 s run (0.69 s against 0.45 s, measured),
    for nothing the command line uses (to_pandas() belongs to the Python API, in the user's own
    process). In the console script pandas is therefore absent, as pyarrow and dask allow;
    NESC_COSIM_PANDAS=1 lets it be imported."""

    def find_spec(self, name, path=None, target=None):  # noqa: ANN001 - importlib's protocol
        if name == "pandas" or name.startswith("pandas."):
            raise ModuleNotFoundError("pandas is not imported by the nesc-cosim command (NESC_COSIM_PANDAS=1 "
                                      "allows it)", name=name)
        return None


def entry() -> None:
    """The console script: ``main``, then an exit that skips the interpreter's teardown (about
    0.1 s with rerun loaded). Everything is already flushed and closed by then: the recording
    finished and renamed, helpers and children waited for, shared memory unlinked; what is left
    is done here (the streams flushed, FMUs this process extracted removed)."""
    if "pandas" not in sys.modules and not os.environ.get("NESC_COSIM_PANDAS"):
        sys.meta_path.insert(0, _NoPandas())
    try:
        rc = main()
    except BrokenPipeError:       # the reader went away (| head): what it read is all it wanted
        rc = 0
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    except Exception:  # noqa: BLE001 - a closed pipe: nothing more to say
        pass
    if "nesc_cosim.plant" in sys.modules:
        sys.modules["nesc_cosim.plant"].release_own()
    os._exit(rc if isinstance(rc, int) else 1)


if __name__ == "__main__":
    entry()
