"""``python -m benchmarks [--quick] [--only single,study,growth]``

Speed as ratios against baselines measured in the same run (never a timed test):
1. single: one run of scenarios/fixed_demand.toml (trace decimated to <= 10^4 rows), steps/s
   of the compiled engine, of the plain numpy engine, and of a plain fmpy high-level loop
   (benchmarks/baseline_fmpy.py);
2. study: the paper's full noise study (3 sigma x 200 runs x 300 000 steps through the
   FMUs) on local processes, against a vectorised numpy implementation of the same
   equations without FMUs (benchmarks/numpy_reference.py);
3. growth: steps/s for N = 3, 10, 30, 100 producers and K = 1, 10, 100, 1000 members, and
   the cost per agent-step;
4. kinds: the fixed-demand market built as FMI 3.0 co-simulation FMUs against the same
   market as FMI 2.0 (target: within 20 %), and a model-exchange plant (LagGenerator, RK4)
   against a hand-written C loop making the same FMI calls (benchmarks/me_loop.c, the limit):
   the cost per evaluation of the right-hand side;
5. memory and streaming: the peak RSS of a supervised run (recording on) 100x longer than
   another (target: within 1.2x), and the steps/s of a supervised run streaming its rows to a
   recording against the same run whose rows are dropped (target: streaming costs < 10 %).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path


ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ROOT / "scenarios"


from nesc_cosim.summary import format_table as table


def single(quick: bool) -> str:
    from nesc_cosim import master, scenario

    from . import baseline_fmpy

    sc = scenario.load(SCENARIOS / "fixed_demand.toml")
    rates = {}
    for engine in ("compiled", "plain"):
        s = sc if engine == "compiled" or not quick else scenario.load(SCENARIOS / "fixed_demand.toml",
                                                                        [("run.stop_time", 300.0)])
        ens = master.Ensemble([s], engine=engine)
        trace = master.Trace(master.n_rows(s), 1, len(s.agents))
        t0 = time.perf_counter()
        res = ens.run(trace)
        dt = time.perf_counter() - t0
        ens.close()
        assert res.status == "ok" and trace.rows <= 10_001
        rates[engine] = (s.n_steps / dt, s.n_steps, dt)
    base_T = 30.0 if quick else 300.0
    dt, steps, _ = baseline_fmpy.run(sc, stop_time=base_T)
    rates["fmpy high-level loop (baseline)"] = (steps / dt, steps, dt)
    b = rates["fmpy high-level loop (baseline)"][0]
    rows = [("engine", "steps", "wall s", "steps/s", "x baseline")]
    for name, (rate, steps, dt) in rates.items():
        rows.append((name, steps, f"{dt:.3f}", f"{rate:,.0f}", f"{rate / b:.1f}"))
    return ("1. one run of fixed_demand.toml (4 FMUs, 4 agents; target >= 500 000 steps/s and >= 10x the baseline)\n"
            + table(rows))


def study(quick: bool) -> str:
    from nesc_cosim import sweep

    from . import numpy_reference

    runs = 20 if quick else 200
    with tempfile.TemporaryDirectory() as tmp:
        spec = sweep.spec_from(SCENARIOS / "fixed_demand_noise.toml", runs=runs)
        t0 = time.perf_counter()
        res = sweep.run(spec, Path(tmp), sweep.LocalExecutor(os.cpu_count()), progress=False)
        ours = time.perf_counter() - t0
    cores = os.cpu_count() or 1
    ref, samples = numpy_reference.study(runs=runs)
    members = 3 * runs
    rows = [("implementation", "runs", "wall s", "cores", "CPU s per run"),
            ("nesc-cosim sweep, FMUs, compiled engine", members, f"{ours:.1f}", cores, f"{ours * cores / members:.4f}"),
            ("vectorised numpy, no FMUs (reference)", members, f"{ref:.1f}", 1, f"{ref / members:.4f}")]
    means = ", ".join(f"{p.mean:.4f}" for p in res.points)
    return (f"2. the noise study, 3 sigma x {runs} runs x 300 000 steps (target: <= 60 s wall on 2 cores)\n"
            + table(rows)
            + f"\nwall ratio ours / numpy = {ours / ref:.2f}; per-run CPU ratio = {ours * cores / ref:.2f}"
            + f"\nmean lambda per sigma: {means} (numpy reference: "
            + ", ".join(f"{samples[:, g * runs:(g + 1) * runs].mean():.4f}" for g in range(3)) + ")")


def market_raw(N: int, K: int, steps: int) -> dict:
    raw = {"title": f"market N={N}", "run": {"step": 0.01, "stop_time": steps * 0.01, "seed": 1},
           "record": {"every": steps},  # no trace rows in the loop: the cost of the step itself
           "fmus": {"market": {"fmu": "Market", "build": {"N": N}, "parameters": {"U_d": 100.0 * N}}},
           "agents": {}}
    for i in range(1, N + 1):
        raw["fmus"][f"p{i}"] = {"fmu": "Producer", "parameters": {"U": 50.0 + 5.0 * i}}
        raw["agents"][f"p{i}"] = {"algorithm": "nesc", "drives": [f"p{i}.u", f"market.u_{i}"], "measures": f"p{i}.J",
                                  "a": 20.0, "gamma": 0.02, "epsilon": 1 / 3, "kappa": 0.1 + 0.0013 * i}
    raw["agents"]["regulator"] = {"algorithm": "gradient", "kind": "gradient", "gamma": 0.02, "epsilon": 1 / 3,
                                  "drives": [f"p{i}.lambda" for i in range(1, N + 1)] + ["market.lambda"],
                                  "measures": "market.grad"}
    return raw


def growth(quick: bool) -> str:
    from nesc_cosim import master, scenario

    Ns = (3, 10, 30) if quick else (3, 10, 30, 100)
    Ks = (1, 10, 100) if quick else (1, 10, 100, 1000)
    budget = 2e5 if quick else 2e6          # agent-steps per measurement
    rows = [("N producers", "K members", "steps", "steps/s", "member-steps/s", "ns per agent-step")]
    for N in Ns:
        for K in Ks:
            steps = max(2000, int(budget / (K * (N + 1))))
            raw = market_raw(N, K, steps)
            members = [scenario.from_dict(scenario.apply_sets(raw, [("run.seed", 1 + k)], Path("growth.toml")),
                                          Path("growth.toml")) for k in range(K)]
            ens = master.Ensemble(members, engine="compiled")
            t0 = time.perf_counter()
            res = ens.run()
            dt = time.perf_counter() - t0
            ens.close()
            assert res.status == "ok", res.message
            rows.append((N, K, steps, f"{steps / dt:,.0f}", f"{steps * K / dt:,.0f}",
                         f"{dt / (steps * K * (N + 1)) * 1e9:.1f}"))
    return "3. growth (compiled engine, no noise, N + 1 agents and N + 1 FMUs per member)\n" + table(rows)


LAG_ME = {"title": "lag generator, model exchange", "run": {"step": 0.01, "stop_time": 1000.0},
          "record": {"every": 100000},
          "fmus": {"gen": {"fmu": "LagGenerator", "kind": "me", "substeps": 4,
                           "parameters": {"tau": 0.2, "Pref": 3.0}, "inputs": {"lambda": 2.0}}},
          "agents": {"gen": {"algorithm": "nesc", "drives": "gen.u", "measures": "gen.J", "a": 0.5, "gamma": 0.1,
                             "epsilon": 0.3, "kappa": 0.5, "u0": 1.0}}}


def _me_limit(steps: int, nsub: int) -> float:
    """Seconds of benchmarks/me_loop.c over the same FMU (FMI 2.0 model exchange)."""
    import ctypes
    import subprocess
    import zipfile

    from fmpy import read_model_description

    from nesc_cosim import fmu_build

    fmu = fmu_build.build_fmu("LagGenerator")
    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    with tempfile.TemporaryDirectory() as tmp:
        lib = Path(tmp) / "me_loop.so"
        subprocess.run(["gcc", "-O2", "-fPIC", "-shared", "-ffp-contract=off", "-o", str(lib),
                        str(Path(__file__).with_name("me_loop.c")), "-ldl"], check=True)
        with zipfile.ZipFile(fmu) as zf:
            zf.extractall(tmp)
        so = Path(tmp) / "binaries" / "linux64" / "LagGenerator.so"
        f = ctypes.CDLL(str(lib)).me_loop
        f.restype = ctypes.c_double
        f.argtypes = [ctypes.c_char_p, ctypes.c_char_p, ctypes.c_char_p, ctypes.c_uint, ctypes.c_double,
                      ctypes.c_uint, ctypes.c_long, ctypes.c_long, ctypes.c_double, ctypes.POINTER(ctypes.c_double)]
        out = ctypes.c_double()
        dt = f(str(so).encode(), md.guid.encode(), Path(tmp, "resources").as_uri().encode(), vr["u"], 4.0, vr["J"],
               steps, nsub, 0.01, ctypes.byref(out))
        if dt < 0:
            raise RuntimeError(f"me_loop failed ({dt})")
        return dt


def kinds(quick: bool) -> str:
    from nesc_cosim import master, scenario

    repeats = 3
    stop = 300.0 if quick else 3000.0

    def market(fmi: int):
        sets = [("run.stop_time", stop), ("record.every", 10**9)]
        sets += [(f"fmus.{f}.fmi_version", fmi) for f in ("producer1", "producer2", "producer3", "market")]
        return scenario.load(SCENARIOS / "fixed_demand.toml", sets)

    def rate(sc) -> float:
        ens = master.Ensemble([sc], engine="compiled")
        t0 = time.perf_counter()
        res = ens.run()
        dt = time.perf_counter() - t0
        ens.close()
        assert res.status == "ok", res.message
        return sc.n_steps / dt

    sc2, sc3 = market(2), market(3)
    r2, r3 = [], []
    for _ in range(repeats):   # interleaved, so that load on the machine hits both alike
        r2.append(rate(sc2))
        r3.append(rate(sc3))
    r2.sort()
    r3.sort()
    m2, m3 = r2[repeats // 2], r3[repeats // 2]
    rows = [("plant", "steps", "steps/s (median of 3)", "min", "max", "ratio"),
            ("fixed_demand, FMI 2.0 CS", sc2.n_steps, f"{m2:,.0f}", f"{r2[0]:,.0f}", f"{r2[-1]:,.0f}", "1.00"),
            ("fixed_demand, FMI 3.0 CS", sc3.n_steps, f"{m3:,.0f}", f"{r3[0]:,.0f}", f"{r3[-1]:,.0f}",
             f"{m3 / m2:.2f}")]
    # model exchange: cost per right-hand-side evaluation (4 per RK4 sub-step)
    raw = dict(LAG_ME, run={"step": 0.01, "stop_time": 100.0 if quick else 1000.0})
    sc = scenario.from_dict(raw, Path("lag_me.toml"))
    nsub = sc.fmus[0].substeps
    evals = sc.n_steps * nsub * 4
    ours, limit = [], []
    for _ in range(repeats):
        ours.append(sc.n_steps / rate(sc))
        limit.append(_me_limit(sc.n_steps, nsub))
    ours.sort()
    limit.sort()

    def ns(x: float) -> str:
        return f"{x / evals * 1e9:.1f}"

    o, li = ours[repeats // 2], limit[repeats // 2]
    rows2 = [("model exchange, LagGenerator (RK4, 4 sub-steps)", "RHS evaluations", "ns per evaluation (median)",
              "min", "max", "ratio to the limit"),
             ("nesc-cosim (compiled engine, one NESC agent)", evals, ns(o), ns(ours[0]), ns(ours[-1]),
              f"{o / li:.2f}"),
             ("hand-written C loop, same FMI calls (the limit)", evals, ns(li), ns(limit[0]), ns(limit[-1]), "1.00")]
    return ("4. FMU kinds: FMI 3.0 co-simulation against FMI 2.0 (target: within 20 %), and model exchange "
            "against the C limit\n" + table(rows) + "\n\n" + table(rows2))


def _peak_rss(args: list[str]) -> float:
    """MB: the peak resident set of the largest process of a CLI run (measured in a fresh process)."""
    import json
    import subprocess
    import sys

    code = ("import json, resource, subprocess, sys; r = subprocess.run(sys.argv[1:], capture_output=True); "
            "print(json.dumps([r.returncode, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss]))")
    out = subprocess.run([sys.executable, "-c", code, sys.executable, "-m", "nesc_cosim", *args], capture_output=True,
                         text=True, check=True)
    rc, kb = json.loads(out.stdout.strip().splitlines()[-1])
    assert rc == 0, args
    return kb / 1024


def memory(quick: bool) -> str:
    from nesc_cosim import recording, scenario, summary, supervise

    base_T = 300.0 if quick else 3000.0
    rows = [("run (quadratic_nesc, recording every 10 steps)", "steps", "peak RSS MB", "ratio")]
    with tempfile.TemporaryDirectory() as tmp:
        rss = {}
        for T in (base_T, 100 * base_T):
            args = ["run", str(SCENARIOS / "quadratic_nesc.toml"), "--stop-time", str(T), "--set", "record.every=10",
                    "--no-progress", "--out", str(Path(tmp) / f"r{int(T)}.rrd")]
            rss[T] = _peak_rss(args)
        r0 = rss[base_T]
        for T, mb in rss.items():
            rows.append((f"{T:g} s", int(T / 0.01), f"{mb:.1f}", f"{mb / r0:.2f}"))
        # streaming: the same supervised run, its rows written to a recording or dropped
        rows2 = [("supervised run of fixed_demand", "rows", "steps/s dropped (median of 3)",
                  "steps/s streamed (median of 3)", "ratio")]
        for every in (None, 10):
            sets = [("run.stop_time", 3000.0 if quick else 30000.0)] + ([("record.every", every)] if every else [])
            sc = scenario.load(SCENARIOS / "fixed_demand.toml", sets)
            rates = {"dropped": [], "streamed": []}
            for _ in range(3):
                for mode in ("dropped", "streamed"):
                    state = {}

                    def on_start(sc_ne, note, state=state, mode=mode):
                        if mode == "streamed":
                            state["w"] = recording.Writer(Path(tmp) / "s.rrd", sc_ne)
                            state["a"] = summary.Accumulator(sc_ne)

                    def on_rows(t, data, state=state):
                        if "w" in state:
                            state["w"].add(t, data)
                            state["a"].add(t, data[:, 0, :, 0])

                    t0 = time.perf_counter()
                    res, _, _ = supervise.run(sc, progress=False, on_start=on_start, on_rows=on_rows)
                    if "w" in state:
                        state["w"].finish(state["a"].finish(res))
                    rates[mode].append(sc.n_steps / (time.perf_counter() - t0))
            med = {k: sorted(v)[1] for k, v in rates.items()}
            label = "default decimation (record.max_rows = 10000)" if every is None else f"a row every {every} steps"
            rows2.append((label, f"{(sc.n_steps - 1) // sc.record.every + 2:,}", f"{med['dropped']:,.0f}",
                          f"{med['streamed']:,.0f}", f"{med['streamed'] / med['dropped']:.2f}"))
    return ("5. memory and streaming (targets: peak RSS of the 100x longer run within 1.2x; streaming >= 0.9x)\n"
            + table(rows) + "\n\n" + table(rows2))


def main() -> None:
    p = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="smaller sizes (about a minute)")
    p.add_argument("--only", default="single,study,growth,kinds,memory")
    args = p.parse_args()
    for name in args.only.split(","):
        print({"single": single, "study": study, "growth": growth, "kinds": kinds, "memory": memory}[name](args.quick),
              flush=True)
        print(flush=True)


if __name__ == "__main__":
    main()
