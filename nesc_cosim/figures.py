"""The paper's Figures 1-4 from the shipped scenarios (``nesc-cosim figures``).

Everything is written under ``--out``. Runs are read back from their recordings when a
recording of exactly that scenario is already there (or copied from the user's own
``runs/``), and the noise study resumes from its sweep folder (or from a copy of the
user's ``sweeps/fixed_demand_noise`` when that is the same sweep), so a second call
redraws without simulating and the user's own results are never replaced.
"""

from __future__ import annotations

import os
import shutil
import sys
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


USER_RUNS, USER_SWEEPS = Path("runs"), Path("sweeps")   # where the CLI puts them: read, never written


def run_or_reuse(name: str, sets: list, runs_dir: Path) -> tuple[scenario.Scenario, dict]:
    """The recording of scenario ``name`` (with ``sets``) in ``runs_dir``: reused if it matches,
    else copied from the user's own ``runs/`` where a recording there matches (the same scenario
    document), else run and written."""
    sc = scenario.load(SCENARIOS / name, sets)
    path = runs_dir / f"{Path(name).stem}.rrd"
    theirs = USER_RUNS / path.name
    for cand in [path] + ([theirs] if theirs.resolve() != path.resolve() else []):
        if not cand.is_file():
            continue
        try:
            rec = recording.read(cand)
        except Exception:  # noqa: BLE001 - an unreadable old recording is simply made again
            continue
        if rec.get("/scenario", "") == recording.scenario_document(sc):
            if cand is not path:
                tmp = path.with_name(f".{path.name}.{os.getpid()}.part")
                shutil.copyfile(cand, tmp)
                os.replace(tmp, path)
            return sc, rec
    result, trace = simulate(sc)
    recording.write(path, sc, trace, summarize(sc, trace, result))
    return sc, recording.read(path)


def _caption(path: Path, text: str) -> None:
    path.with_suffix(".txt").write_text(text.strip() + "\n")


DPI = 200
FORMATS = ("png", "pdf", "svg")     # the PNG for a quick look, vector PDF and SVG for papers


def _save(fig, path: Path) -> Path:
    """The figure as PNG (DPI) and, beside it, as vector PDF and SVG; returns the PNG's path."""
    plt = _plt()
    fig.tight_layout()
    for fmt in FORMATS:
        fig.savefig(path.with_suffix(f".{fmt}"), dpi=DPI)
    plt.close(fig)
    return path


# colours: the three algorithms, and the markers kept apart from them
COLOURS = {"NESC": "#1f77b4", "Frihauf et al.": "#ff7f0e", "Frihauf et al., filtered": "#2ca02c"}
START, TARGET = "black", "darkviolet"
EPS_NOTE = ("The bilinear runs use epsilon = {eps:g} for all three algorithms where the paper prints epsilon = 1: "
            "with epsilon = 1, NESC does not converge on this game (measured; see scenarios/bilinear_nesc.toml).")


def figure1_2(out: Path, runs: list[tuple]) -> list[Path]:
    plt = _plt()
    sc0 = runs[0][0]
    a = sc0.agents[0]
    params = f"a = {a.a:g}, gamma = {a.gamma:g}, epsilon = {a.epsilon:g}, kappa = ({sc0.agents[0].kappa:g}, " \
             f"{sc0.agents[1].kappa:g}), h = {sc0.step:g} s, T = {sc0.stop_time:g} s, recorded every " \
             f"{sc0.record.every * sc0.step:g} s"
    fig, ax = plt.subplots(figsize=(6, 5))
    for (sc, rec), (_, label, style) in zip(runs, BILINEAR):
        u1, u2 = rec["/u/player1"][1], rec["/u/player2"][1]
        ax.plot(u1, u2, style, lw=0.8, color=COLOURS[label], label=label)
    u0 = (sc0.agents[0].u0, sc0.agents[1].u0)
    ax.plot(*u0, "o", mfc="none", mec=START, mew=1.5, ms=9, label="u(0)", zorder=5)
    ax.plot(*sc0.nash[:2], "*", color=TARGET, ms=14, label="u*", zorder=5)
    ax.set_xlabel("u1")
    ax.set_ylabel("u2")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("Fig. 1: input trajectories, bilinear game", fontsize=10)
    p1 = _save(fig, out / "fig1_trajectories.png")
    eps = EPS_NOTE.format(eps=a.epsilon)
    _caption(p1, f"Figure 1. Input trajectories of the bilinear game J1 = (u1 - 2)(u2 + 3), J2 = -J1 from "
                 f"u(0) = {u0} (black circle) towards u* = {sc0.nash[:2]} (violet star), for NESC and both "
                 f"variants of Frihauf et al. Parameters: {params}. {eps}")
    fig, axes = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    for (sc, rec), (_, label, style) in zip(runs, BILINEAR):
        for ax, agent in zip(axes, ("player1", "player2")):
            t, u = rec[f"/u/{agent}"]
            ax.plot(t, u, style, lw=0.8, color=COLOURS[label], label=label)
    for ax, name, ne in zip(axes, ("u1", "u2"), sc0.nash):
        ax.axhline(ne, color=TARGET, lw=0.8, ls=":", label=f"{name}* = {ne:g}")
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    axes[1].set_xlabel("t [s]")
    axes[0].legend(fontsize=8, loc="upper right")
    axes[0].set_title("Fig. 2: u1 and u2 over time (NESC solid, Frihauf dash-dot, filtered dashed)", fontsize=10)
    p2 = _save(fig, out / "fig2_inputs.png")
    _caption(p2, f"Figure 2. u1 and u2 over time for NESC (solid), the original algorithm of Frihauf et al. "
                 f"(dash-dot) and its filtered version (dashed); dotted: the NE. Parameters: {params}. {eps}")
    return [p1, p2]


def _running_mean(t, v, width: float):
    """The mean of v over the last ``width`` seconds at every sample (a dither period or more)."""
    from .summary import trailing_mean

    if len(t) < 2:
        return v
    return trailing_mean(v, max(1, int(round(width / float(t[1] - t[0])))))


def figure3(out: Path, sc: scenario.Scenario, rec: dict) -> Path:
    import numpy as np

    plt = _plt()
    producers = [a for a in sc.agents if a.kind != "gradient"]
    regulator = [a for a in sc.agents if a.kind == "gradient"]
    fig, axes = plt.subplots(4, 1, figsize=(7, 9), sharex=True)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    ne = dict(zip(sc.agent_names, sc.nash)) if sc.nash is not None else {}
    for j, a in enumerate(producers):
        c = colours[j % len(colours)]
        t, u = rec[f"/u/{a.name}"]
        axes[0].plot(t, u, lw=0.8, color=c, label=a.name)
        if a.name in ne:
            axes[0].axhline(ne[a.name], color=c, lw=0.8, ls=":")
        t, z = rec[f"/z/{a.name}"]
        axes[2].plot(t, z, lw=0.8, color=c)
    for a in regulator:
        t, u = rec[f"/u/{a.name}"]
        axes[1].plot(t, u, lw=0.8, color="black", label="lambda (regulator)")
        if a.name in ne:
            axes[1].axhline(ne[a.name], color=TARGET, lw=0.8, ls=":", label=f"lambda* = {ne[a.name]:.4g}")
    # xi carries the demodulated dither: drawn faint, with its mean over three periods of the
    # slowest dither on top and the axis scaled to the means (producer 1's dither band would
    # otherwise swamp the panel)
    width = 3.0 / min(a.kappa for a in producers) if producers else 10.0
    lo, hi = np.inf, -np.inf
    for j, a in enumerate(sc.agents):
        t, xi = rec[f"/xi/{a.name}"]
        c = "black" if a.kind == "gradient" else colours[j % len(colours)]
        axes[3].plot(t, xi, lw=0.4, color=c, alpha=0.2)
        m = _running_mean(t, xi, width)
        axes[3].plot(t, m, lw=1.0, color=c)
        settled = m[len(m) // 20:]
        lo, hi = min(lo, float(settled.min())), max(hi, float(settled.max()))
    if np.isfinite(lo) and hi > lo:
        pad = 0.1 * (hi - lo)
        axes[3].set_ylim(lo - pad, hi + pad)
    for ax, name in zip(axes, ("u (producers)", "lambda", "z (producers)", f"xi ({width:.3g} s mean)")):
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, ncol=3)
    axes[1].legend(fontsize=8)
    axes[3].set_xlabel("t [s]")
    p = sc.agents[0]
    axes[0].set_title(f"Fig. 3: fixed-demand problem, N = {len(producers)}, a = {p.a:g}, gamma = {p.gamma:g}, "
                      f"epsilon = {p.epsilon:.3g}", fontsize=10)
    path = _save(fig, out / "fig3_fixed_demand.png")
    U = [f.parameters[0][3] for f in sc.fmus if f.parameters and f.parameters[0][0] == "U"]
    _caption(path, f"Figure 3. Time evolution of all states (u, z, xi) of the fixed-demand problem: producers with "
                   f"U = {U}, demand U_d = 350, kappa = {[a.kappa for a in producers]}, a = {p.a:g}, "
                   f"gamma = {p.gamma:g}, epsilon = {p.epsilon:.4g}, zero initial conditions, h = {sc.step:g} s, "
                   f"T = {sc.stop_time:g} s. NE (dotted): {[round(v, 3) for v in sc.nash]}. The price lambda "
                   f"has a panel of its own; xi is drawn as its mean over {width:.3g} s, three periods of the slowest "
                   f"dither (faint: every sample).")
    return path


def figure4(out: Path, quick: bool, sweeps_dir: Path, progress: bool) -> Path:
    import numpy as np

    plt = _plt()
    kw = dict(runs=10, sets=[("run.stop_time", 600.0)]) if quick else {}
    spec = sweep.spec_from(SCENARIOS / "fixed_demand_noise.toml", **kw)
    folder = sweeps_dir / ("fixed_demand_noise_quick" if quick else "fixed_demand_noise")
    mine = USER_SWEEPS / "fixed_demand_noise"
    if not sweep.matches(spec, folder) and sweep.matches(spec, mine) and mine.resolve() != folder.resolve():
        # the user ran this very sweep: its chunks are copied (each still checked by its content key)
        (folder / "chunks").mkdir(parents=True, exist_ok=True)
        for f in (folder / "chunks").glob("*.npz"):
            f.unlink()
        for f in (mine / "chunks").glob("*.npz"):
            shutil.copyfile(f, folder / "chunks" / f.name)
        shutil.copyfile(mine / "sweep.json", folder / "sweep.json")
        print(f"nesc-cosim: note: figure 4 reuses the sweep in {mine} (copied into {folder})", file=sys.stderr)
    # the same sweep resumes (no work when complete); results of another sweep there are replaced
    result = sweep.run(spec, folder, sweep.LocalExecutor(), progress=progress,
                       fresh=not sweep.matches(spec, folder))
    base = scenario.load(SCENARIOS / "fixed_demand_noise.toml", list(spec.sets))
    lam_star = base.nash[base.agent_names.index(spec.quantity)] if base.nash is not None else None
    pts = result.points
    fig, axes = plt.subplots(1, len(pts), figsize=(4.2 * len(pts), 3.6), squeeze=False)
    for ax, pt in zip(axes[0], pts):
        total = max(1, int(pt.counts.sum()))
        if pt.counts.size:
            ax.stairs(pt.counts / total, pt.edges, fill=True, color="#4c72b0")
        if lam_star is not None:
            ax.axvline(lam_star, color=TARGET, lw=1.2, ls="--", label=f"lambda* = {lam_star:.4f}")
        ax.axvline(pt.mean, color="black", lw=0.8, label=f"mean = {pt.mean:.4f}")
        sigma = pt.point.get("noise.sigma")
        ax.set_title(f"sigma = {sigma:g}" if sigma is not None else pt.label, fontsize=10)
        ax.set_xlabel("price lambda")
        ax.set_ylabel("frequency")
        ax.legend(fontsize=7, loc="upper right")
        ax.text(0.02, 0.97, f"std {pt.std:.3g}\n{pt.members - pt.failed} runs", transform=ax.transAxes, va="top",
                fontsize=8)
    h = base.step
    fig.suptitle(f"Fig. 4: price distributions under measurement noise (sigma per communication step, "
                 f"h = {h:g} s: std(lambda) grows as sigma sqrt(h))", fontsize=10)
    path = _save(fig, out / "fig4_price_distribution.png")
    sig = ", ".join(f"sigma = {p.point.get('noise.sigma', float('nan')):g}" for p in pts)
    ratio = [p.std / (p.point.get("noise.sigma", np.nan) * np.sqrt(h)) for p in pts]
    _caption(path, f"Figure 4. Price (lambda) frequency distributions of the fixed-demand problem with Gaussian "
                   f"measurement noise on the producers' costs ({sig}); sigma is the standard deviation of one "
                   f"sample per communication step (h = {h:g} s), so the price's spread grows as sigma sqrt(h) "
                   f"(here std / (sigma sqrt(h)) = {', '.join(f'{r:.3g}' for r in ratio)}). {spec.runs} runs per "
                   f"sigma, the last {spec.window:g} s of each sampled every {spec.sample_every:g} s, bins of "
                   f"{spec.bin_width:g}; dashed: lambda* = {lam_star:.4f}, solid: the mean. Means and stds: "
                   + "; ".join(f"{p.label}: {p.mean:.4f}, {p.std:.3g}" for p in pts) + ".")
    return path


def make_all(out: Path, *, quick: bool = False, progress: bool = True) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    runs_dir, sweeps_dir = out / "runs", out / "sweeps"   # everything written stays under --out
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
        # every 4th step: ~35 points per dither period (the default decimation drew the Frihauf curve jagged)
        runs = [run_or_reuse(name, short + [("record.every", 4)], runs_dir) for name, _, _ in BILINEAR]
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
