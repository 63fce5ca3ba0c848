"""`nesc-cosim figures --quick`: the paper's four figures as non-empty PNGs with
their captions, and a second call that reuses what the first one made."""

from __future__ import annotations


from PIL import Image

from conftest import run_cli

NAMES = ["fig1_trajectories", "fig2_inputs", "fig3_fixed_demand", "fig4_price_distribution"]


def test_figures_quick(tmp_path):
    out = tmp_path / "figs"
    r = run_cli("figures", "--out", str(out), "--quick", "--no-progress", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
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
