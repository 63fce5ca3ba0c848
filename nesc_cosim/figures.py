"""The paper's Figures 1-4 from the shipped scenarios (``nesc-cosim figures``).

Runs are read back from their recordings when a recording of exactly that
scenario text is already there, and the noise study resumes from its sweep
folder, so a second call redraws without simulating.
"""

from __future__ import annotations

from pathlib import Path


from . import recording, scenario, sweep
from .master import simulate
from .summary import summarize

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ROOT / "scenarios"
BILINEAR = (("bilinear_nesc.toml", "NESC", "-"), ("bilinear_frihauf.toml", "Frihauf et al.", "-."),
            ("bilinear_frihauf_filtered.toml", "Frihauf et al., filtered", "--"))


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def run_or_reuse(name: str, sets: list, runs_dir: Path) -> tuple[scenario.Scenario, dict]:
    """The recording of scenario ``name`` (with ``sets``): reused if it matches, else run and written."""
    sc = scenario.load(SCENARIOS / name, sets)
    path = runs_dir / f"{Path(name).stem}.rrd"
    if path.is_file():
        try:
            rec = recording.read(path)
            if rec.get("/scenario", "") == recording.scenario_document(sc):
                return sc, rec
        except Exception:  # noqa: BLE001 - an unreadable old recording is simply made again
            pass
    result, trace = simulate(sc)
    recording.write(path, sc, trace, summarize(sc, trace, result))
    return sc, recording.read(path)


def _caption(path: Path, text: str) -> None:
    path.with_suffix(".txt").write_text(text.strip() + "\n")


def figure1_2(out: Path, runs: list[tuple]) -> list[Path]:
    plt = _plt()
    sc0 = runs[0][0]
    a = sc0.agents[0]
    params = f"a = {a.a:g}, gamma = {a.gamma:g}, epsilon = {a.epsilon:g}, kappa = ({sc0.agents[0].kappa:g}, " \
             f"{sc0.agents[1].kappa:g}), h = {sc0.step:g} s, T = {sc0.stop_time:g} s"
    fig, ax = plt.subplots(figsize=(6, 5))
    for (sc, rec), (_, label, style) in zip(runs, BILINEAR):
        u1, u2 = rec["/u/player1"][1], rec["/u/player2"][1]
        ax.plot(u1, u2, style, lw=1.0, label=label)
    u0 = (sc0.agents[0].u0, sc0.agents[1].u0)
    ax.plot(*u0, "o", mfc="none", mec="green", ms=9, label="u(0)")
    ax.plot(*sc0.nash[:2], "*", color="darkviolet", ms=13, label="u*")
    ax.set_xlabel("u1")
    ax.set_ylabel("u2")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=8)
    ax.set_title("Fig. 1: input trajectories, bilinear game", fontsize=10)
    fig.tight_layout()
    p1 = out / "fig1_trajectories.png"
    fig.savefig(p1, dpi=130)
    plt.close(fig)
    _caption(p1, f"Figure 1. Input trajectories of the bilinear game J1 = (u1 - 2)(u2 + 3), J2 = -J1 from "
                 f"u(0) = {u0} (green circle) towards u* = {sc0.nash[:2]} (violet star), for NESC and both "
                 f"variants of Frihauf et al. Parameters: {params}.")
    fig, axes = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    for (sc, rec), (_, label, style) in zip(runs, BILINEAR):
        for ax, agent in zip(axes, ("player1", "player2")):
            t, u = rec[f"/u/{agent}"]
            ax.plot(t, u, style, lw=1.0, label=label)
    for ax, name, ne in zip(axes, ("u1", "u2"), sc0.nash):
        ax.axhline(ne, color="gray", lw=0.6)
        ax.set_ylabel(name)
    axes[1].set_xlabel("t [s]")
    axes[0].legend(fontsize=8, loc="upper right")
    axes[0].set_title("Fig. 2: u1 and u2 over time (NESC solid, Frihauf dash-dot, filtered dashed)", fontsize=10)
    fig.tight_layout()
    p2 = out / "fig2_inputs.png"
    fig.savefig(p2, dpi=130)
    plt.close(fig)
    _caption(p2, f"Figure 2. u1 and u2 over time for NESC (solid), the original algorithm of Frihauf et al. "
                 f"(dash-dot) and its filtered version (dashed). Parameters: {params}.")
    return [p1, p2]


def figure3(out: Path, sc: scenario.Scenario, rec: dict) -> Path:
    plt = _plt()
    fig, axes = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    for ax, state in zip(axes, ("u", "z", "xi")):
        for a in sc.agents:
            t, v = rec[f"/{state}/{a.name}"]
            ax.plot(t, v, lw=0.8, label="lambda (regulator)" if a.algorithm == "gradient" else a.name)
        ax.set_ylabel(state)
    axes[0].legend(fontsize=8, ncol=2)
    axes[2].set_xlabel("t [s]")
    p = sc.agents[0]
    axes[0].set_title(f"Fig. 3: fixed-demand problem, N = {len(sc.agents) - 1}, a = {p.a:g}, gamma = {p.gamma:g}, "
                      f"epsilon = {p.epsilon:.3g}", fontsize=10)
    fig.tight_layout()
    path = out / "fig3_fixed_demand.png"
    fig.savefig(path, dpi=130)
    plt.close(fig)
    U = [f.parameters[0][3] for f in sc.fmus if f.parameters and f.parameters[0][0] == "U"]
    _caption(path, f"Figure 3. Time evolution of all states (u, z, xi) of the fixed-demand problem: producers with "
                   f"U = {U}, demand U_d = 350, kappa = {[a.kappa for a in sc.agents[:-1]]}, a = {p.a:g}, "
                   f"gamma = {p.gamma:g}, epsilon = {p.epsilon:.4g}, zero initial conditions, h = {sc.step:g} s, "
                   f"T = {sc.stop_time:g} s. NE: {[round(v, 3) for v in sc.nash]}.")
    return path


def figure4(out: Path, quick: bool, sweeps_dir: Path, progress: bool) -> Path:
    kw = dict(runs=10, sets=[("run.stop_time", 600.0)]) if quick else {}
    spec = sweep.spec_from(SCENARIOS / "fixed_demand_noise.toml", **kw)
    folder = sweeps_dir / ("fixed_demand_noise_quick" if quick else "fixed_demand_noise")
    # the same sweep resumes (no work when complete); results of another sweep there are replaced
    result = sweep.run(spec, folder, sweep.LocalExecutor(), progress=progress,
                       fresh=not sweep.matches(spec, folder))
    path = out / "fig4_price_distribution.png"
    sweep._figure(result, path)
    sig = ", ".join(p.label for p in result.points)
    _caption(path, f"Figure 4. Price (lambda) frequency distributions of the fixed-demand problem with Gaussian "
                   f"measurement noise on the producers' costs ({sig}); {spec.runs} runs per sigma, the last "
                   f"{spec.window:g} s of each sampled every {spec.sample_every:g} s, bins of {spec.bin_width:g}. "
                   "Means and stds: " + "; ".join(f"{p.label}: {p.mean:.4f}, {p.std:.3g}" for p in result.points)
             + ".")
    return path


def make_all(out: Path, *, quick: bool = False, progress: bool = True) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    runs_dir = out / "runs" if quick else Path("runs")
    sweeps_dir = out / "sweeps" if quick else Path("sweeps")
    runs_dir.mkdir(parents=True, exist_ok=True)
    short = [("run.stop_time", 300.0)] if quick else []
    steps = ["bilinear runs", "figures 1 and 2", "fixed-demand run", "figure 3", "noise study and figure 4"]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(steps), desc="figures", unit="step")

    def tick(name: str) -> None:
        if bar is not None:
            bar.set_postfix_str(name)
            bar.update(1)

    paths: list[Path] = []
    try:
        runs = [run_or_reuse(name, short, runs_dir) for name, _, _ in BILINEAR]
        tick(steps[0])
        paths += figure1_2(out, runs)
        tick(steps[1])
        sc, rec = run_or_reuse("fixed_demand.toml", short, runs_dir)
        tick(steps[2])
        paths.append(figure3(out, sc, rec))
        tick(steps[3])
        paths.append(figure4(out, quick, sweeps_dir, progress=False))
        tick(steps[4])
    finally:
        if bar is not None:
            bar.close()
    return paths
