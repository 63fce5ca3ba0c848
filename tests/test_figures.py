"""`nesc-cosim figures --quick`: the paper's four figures as non-empty PNGs with
their captions, a second call that reuses what the first one made, and the user's own
`runs/` and `sweeps/` read but never written."""

from __future__ import annotations


from PIL import Image

from conftest import SCENARIOS, run_cli

NAMES = ["fig1_trajectories", "fig2_inputs", "fig3_fixed_demand", "fig4_price_distribution"]


def test_figures_quick(tmp_path):
    out = tmp_path / "figs"
    # the user's own results where the CLI puts them: a recording of another run under a name
    # figures uses, and the quick noise study run by hand (the same sweep figure 4 needs)
    (tmp_path / "runs").mkdir()
    theirs = tmp_path / "runs" / "bilinear_nesc.rrd"
    theirs.write_bytes(b"the user's own recording")
    r = run_cli("sweep", str(SCENARIOS / "fixed_demand_noise.toml"), "--runs", "10", "--stop-time", "600",
                "--no-progress", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    users = {p: p.read_bytes() for p in (tmp_path / "sweeps").rglob("*") if p.is_file()}
    r = run_cli("figures", "--out", str(out), "--quick", "--no-progress", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "figure 4 reuses the sweep in sweeps/fixed_demand_noise" in r.stderr
    assert theirs.read_bytes() == b"the user's own recording"
    assert {p: p.read_bytes() for p in (tmp_path / "sweeps").rglob("*") if p.is_file()} == users
    assert sorted(p.name for p in tmp_path.iterdir()) == ["figs", "runs", "sweeps"]
    for name in NAMES:
        png = out / f"{name}.png"
        assert png.stat().st_size > 20_000
        w, h = Image.open(png).size
        assert w > 500 and h > 300
        caption = (out / f"{name}.txt").read_text()
        assert "Figure" in caption and ("gamma" in caption or "sigma" in caption)
        # vector versions beside the PNG, and the PNG at >= 200 dpi (its pHYs chunk)
        assert (out / f"{name}.pdf").read_bytes()[:5] == b"%PDF-"
        assert b"<svg" in (out / f"{name}.svg").read_bytes()[:2000]
        dpi = Image.open(png).info.get("dpi", (0, 0))
        assert round(dpi[0]) >= 200, dpi
    fig1 = (out / "fig1_trajectories.txt").read_text()
    assert "epsilon = 0.2" in fig1 and "the paper prints epsilon = 1" in fig1
    assert "recorded every 0.04 s" in fig1          # not the default decimation's jagged curve
    fig4 = (out / "fig4_price_distribution.txt").read_text()
    assert "lambda* = 43.3333" in fig4 and "sigma sqrt(h)" in fig4
    assert "NE (dotted)" in (out / "fig3_fixed_demand.txt").read_text()
    # the second call reads the recordings and the sweep back instead of simulating
    stamps = {p: p.stat().st_mtime_ns for p in (out / "runs").glob("*.rrd")}
    chunks = {p: p.stat().st_mtime_ns for p in (out / "sweeps").rglob("chunks/*.npz")}
    r = run_cli("figures", "--out", str(out), "--quick", "--no-progress", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert stamps and all(p.stat().st_mtime_ns == s for p, s in stamps.items())
    assert chunks and all(p.stat().st_mtime_ns == s for p, s in chunks.items())
