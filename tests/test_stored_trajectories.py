"""Behaviour unchanged by a refactoring: every shipped scenario, run briefly on both engines, gives
the trajectories and full-rate metrics stored in tests/data/trajectories.json. With the numpy the
file was made with they must agree to the last bit (a digest of every row); with another numpy
(its einsum may round the controllers' matrix exponential differently) to 1e-9 on the stored
samples. ``python tests/test_stored_trajectories.py`` writes the file anew (only when a change of
behaviour is meant)."""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from conftest import SCENARIOS  # noqa: E402

from nesc_cosim import fastpath, master, scenario  # noqa: E402

STORE = HERE / "data" / "trajectories.json"
STOP = 20.0


def shipped() -> list[str]:
    return sorted(p.name for p in SCENARIOS.glob("*.toml"))


def measure(name: str, engine: str) -> dict:
    sc = scenario.load(SCENARIOS / name, [("run.stop_time", STOP), ("record.every", 1)])
    res, trace = master.simulate(sc, engine=engine)
    rows = trace.rows
    h = hashlib.sha256()
    for a in (trace.t[:rows], trace.data[:rows], trace.vars[:rows]):
        h.update(np.ascontiguousarray(a).tobytes())
    for k in sorted(res.metrics):
        h.update(np.ascontiguousarray(res.metrics[k]).tobytes())
    pick = np.linspace(0, rows - 1, 12).astype(int)
    return {"digest": h.hexdigest(), "u": trace.data[pick, 0, :, 0].tolist(), "measured": trace.data[pick, 0, :, 4].tolist(),
            "mean": res.metrics["mean"][0].tolist(), "status": res.status}


@pytest.mark.parametrize("name", shipped())
def test_shipped_scenarios_give_the_stored_trajectories(name):
    stored = json.loads(STORE.read_text())
    assert name in stored["runs"], f"{name} is not in {STORE.name}: run this file to store it"
    want = stored["runs"][name]
    engines = ["plain", "compiled"] if fastpath.available() else ["plain"]
    for engine in engines:
        got = measure(name, engine)
        if stored["numpy"] == np.__version__:
            assert got["digest"] == want["digest"], f"{name} ({engine}): the rows or metrics changed"
        for key in ("u", "measured", "mean"):
            np.testing.assert_allclose(got[key], want[key], rtol=1e-9, atol=1e-12, err_msg=f"{name} {engine} {key}")


if __name__ == "__main__":
    runs = {name: measure(name, "plain") for name in shipped()}
    STORE.write_text(json.dumps({"numpy": np.__version__, "stop_time": STOP, "runs": runs}, indent=1) + "\n")
    print(f"wrote {STORE} ({len(runs)} scenarios)")
