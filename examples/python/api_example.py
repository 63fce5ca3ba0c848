"""Run a scenario from Python, change a parameter, compare, step it and set a gain mid-run, plot:
copy into a notebook.

    python examples/python/api_example.py [OUT.png]
"""

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import nesc_cosim  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
scenario = ROOT / "scenarios" / "fixed_demand.toml"

base = nesc_cosim.run(scenario, run__stop_time=3000.0)
noisy = nesc_cosim.run(scenario, run__stop_time=3000.0, **{"noise.sigma": 500.0})

for name, res in (("noise-free", base), ("sigma = 500", noisy)):
    lam = res.u["regulator"]
    print(f"{name}: verdict {res.verdict}; price over the last 250 s: mean {lam[res.t >= 2750].mean():.4f}, "
          f"std {lam[res.t >= 2750].std():.4f} (lambda* = {res.nash['regulator']:.4f})")

# stepped from Python (in this process): at 1500 s the producers' gamma doubled
with nesc_cosim.session(scenario, run__stop_time=3000.0) as s:
    s.step_until(1500.0)
    print(f"at t = {s.time:g} s the price is {s.get('agents.regulator.u'):.4f}")
    for p in ("producer1", "producer2", "producer3"):
        s.set(f"agents.{p}.gamma", 2 * s.get(f"agents.{p}.gamma"))
    stepped = s.finish()
print(f"stepped: {stepped.verdict} ({stepped.verdict_reason})")

fig, ax = plt.subplots(figsize=(7, 3.5))
for name, res in (("noise-free", base), ("sigma = 500", noisy)):
    ax.plot(res.t, res.u["regulator"], label=name, lw=0.8)
ax.axhline(base.nash["regulator"], color="k", ls="--", lw=0.8, label="lambda*")
ax.set_xlabel("t [s]")
ax.set_ylabel("price lambda")
ax.legend()
out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("api_example.png")
fig.savefig(out, dpi=150, bbox_inches="tight")
print(f"figure: {out}")
