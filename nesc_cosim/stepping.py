"""A co-simulation stepped from Python, as OMSimulator's ``stepUntil`` or fmpy's FMU classes
allow: advance to a time, read and set FMU variables, read the controllers, go on.

    sim = nesc_cosim.Simulation("scenarios/fixed_demand.toml")
    sim.step_until(500.0)
    sim.get("market.price"), sim.agent("producer1")["u"]
    sim.set("market.d", 900.0)          # an input nothing in the scenario drives, or a tunable parameter
    res = sim.finish()                  # to the stop time: the same RunResult as nesc_cosim.run

The FMUs run in this process (as with fmpy: an FMU that crashes takes the interpreter with
it; ``nesc_cosim.run`` supervises). Steps are whole communication steps of the compiled engine
(its C loop paused between slices; ``engine="plain"``: the numpy one, which any machine has), so
a run stepped in pieces, with nothing set, gives the numbers of an unbroken run to the bit.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np

from .scenario import FIELDS, Scenario


STATE = ("z", "u", "xi", "F")          # an agent's controller state, as agent() gives it
# the controller parameters set() may change mid-run: those the controllers' constants are made of
# (the dither's frequency, bounds, delays and the algorithm shape the run and its judging)
TUNABLE = ("gamma", "epsilon", "a", "gain", "washout", "reg", "reg_time")


def session(scenario: str | Path | Scenario, *, engine: str = "auto", **overrides: Any) -> "Simulation":
    """``with nesc_cosim.session(scenario) as s: s.step_until(t); s.get(...); s.set(...)``."""
    return Simulation(scenario, engine=engine, **overrides)


def _closest(name: str, names) -> str | None:
    """The name nearest a misspelt one (difflib's), or None."""
    import difflib

    close = difflib.get_close_matches(name, list(names), n=1)
    return close[0] if close else None


class SimulationError(Exception):
    """A variable that cannot be read or set, or a step asked of a run that has ended."""


class Simulation:
    """One scenario's FMUs and controllers, paused between communication steps."""

    def __init__(self, scenario: str | Path | Scenario, *, engine: str = "auto", **overrides: Any):
        from . import api
        from .master import Ensemble, Samples, Trace
        from .nash import with_nash

        sc = api.load(scenario, **overrides) if not isinstance(scenario, Scenario) else scenario
        sc, _ = with_nash(sc)     # as a run does: the rows measure their distance to it
        self.scenario = sc
        self._ens = Ensemble([sc], engine=engine)
        self.engine = self._ens.engine      # "compiled" where the C stepper builds, else "plain"
        try:
            self._trace, self._samples = Trace.of(sc), Samples.none(1, len(sc.agents))
            if self.engine == "compiled":
                from .fastpath import compiled_steps as steps
            else:
                from .master import plain_steps as steps

            self._steps = steps(self._ens.plan, self._ens, self._trace, self._samples, pause=0)
            self._k, self._cur = next(self._steps)
        except BaseException:
            self._ens.close()
            raise
        self._end = None            # (k, t, status, message) once the run has ended
        self._sets: list = []       # (t, name, value) of every set() of the plant: judged against the start's NE
        self._tuned: list = []      # (t, name, value) of every controller parameter set: the verdict says so
        self._result = None
        self._index = {f.name: pos for pos, f in enumerate(sc.fmus[i] for i in sc.order)}

    # ------------------------------------------------------------- time --
    @property
    def time(self) -> float:
        """The time the simulation is paused at (the start of the next communication step)."""
        if self._end is not None:
            return self._end[1]
        return self.scenario.start_time + self._k * self.scenario.step

    @property
    def done(self) -> bool:
        return self._end is not None

    def step(self, steps: int = 1) -> float:
        """Advance by ``steps`` communication steps (or to the stop time); returns the time."""
        if self._end is not None:
            raise SimulationError(f"the run has ended at t = {self.time:g} s")
        target = self._k + max(0, int(steps))
        if target == self._k:
            return self.time
        try:
            self._k, self._cur = self._steps.send(target)
        except StopIteration as end:
            self._end = end.value
            if self._end[2] == "failed":   # finish() still gives the result up to the failure
                raise SimulationError(self._end[3]) from None
        return self.time

    def step_until(self, t: float) -> float:
        """Advance to the first communication point at or after ``t`` (at most the stop time)."""
        sc = self.scenario
        target = min(sc.n_steps, math.ceil((t - sc.start_time) / sc.step - 1e-9))
        return self.step(target - self._k) if target > self._k else self.time

    # -------------------------------------------------------- variables --
    def _variable(self, name: str):
        sc = self.scenario
        inst, _, var = name.partition(".")
        if inst not in self._index or not var:
            raise SimulationError(f"'{name}': expected instance.variable (instances: {', '.join(self._index)})")
        f = next(f for f in sc.fmus if f.name == inst)
        slave = self._ens.instances[self._index[inst]]
        v = next((v for v in slave.lib.md.modelVariables if v.name == var), None)
        if v is None:
            close = _closest(var, [v.name for v in slave.lib.md.modelVariables])
            raise SimulationError(f"FMU instance '{inst}' has no variable '{var}'"
                                  + (f" (did you mean '{close}'?)" if close else ""))
        if v.type not in ("Real", "Float64"):
            raise SimulationError(f"'{name}' is of type {v.type}: get and set take Real variables")
        return f, slave, v

    def get(self, name: str) -> float:
        """A value now: an FMU variable ('instance.variable'), or an agent's controller state or
        parameter ('agents.NAME.u', z, xi, F; 'agents.NAME.gamma', any agent field)."""
        if name.startswith("agents."):
            agent, field = self._agent_field(name)
            if field in STATE:
                return self.agent(agent.name)[field]
            value = getattr(agent, field)
            if not isinstance(value, (int, float)) or isinstance(value, bool):
                raise SimulationError(f"'{name}' is not a number")
            return float(value)
        _, slave, v = self._variable(name)
        return slave.get([v.valueReference], self.time)[0]

    def _agent_field(self, name: str):
        """The Agent and the field an 'agents.NAME.FIELD' names (a vector agent: its first action)."""
        _, _, rest = name.partition(".")
        owner, _, field = rest.rpartition(".")
        agents = [a for a in self.scenario.agents if owner in (a.name, a.owner)]
        if not agents or not field:
            owners = list(dict.fromkeys(a.owner for a in self.scenario.agents))
            close = _closest(owner, owners)
            raise SimulationError(f"'{name}': no agent '{owner}' (agents: {', '.join(owners)})"
                                  + (f"; did you mean '{close}'?" if close else ""))
        fields = STATE + tuple(f.name for f in dataclasses.fields(agents[0]))
        if field not in fields:
            close = _closest(field, fields)
            raise SimulationError(f"'{name}': an agent has no field '{field}'"
                                  + (f" (did you mean '{close}'?)" if close else ""))
        return agents[0], field

    def _set_agent(self, name: str, value: float) -> None:
        """A controller parameter changed between two steps: the scenario is read again with it
        (so every check of a scenario applies) and the controllers' constants are recomputed in
        place; the engine's shape (which parts it runs) must not change."""
        from . import plan as pl
        from .scenario import ScenarioError, _dump_toml, apply_sets, from_dict

        agent, field = self._agent_field(name)
        if field not in TUNABLE:
            why = ("the controller's state: it is the run's, not a setting" if field in STATE else
                   "the dither frequency also sets the averaging periods the run is judged over"
                   if field == "kappa" else "it is fixed for the run")
            raise SimulationError(f"'{name}' cannot be set while it runs ({why}); settable: {', '.join(TUNABLE)}")
        import tomllib

        sc = self.scenario
        try:
            raw = apply_sets(tomllib.loads(sc.text), [(f"agents.{agent.owner}.{field}", float(value))], sc.file)
            new = from_dict(raw, sc.file, text=_dump_toml(raw))
        except ScenarioError as exc:
            raise SimulationError(str(exc)) from None
        new = dataclasses.replace(new, nash=sc.nash, scale=sc.scale, nash_directions=sc.nash_directions)
        plan, fresh = self._ens.plan, pl._controllers([new])
        for flag in ("noisy", "bounded", "washed", "demodulated", "nonlinear", "delayed", "DL"):
            if fresh[flag] != getattr(plan, flag):
                raise SimulationError(f"'{name}' = {value:g} changes which parts of the controllers run "
                                      f"({flag}): change the scenario instead")
        for key in ("T", "amp0", "coef0", "wc", "nl_q", "nl_r", "nl_w", "nl_c", "nl_itau"):
            dst = getattr(plan, key)
            dst.setflags(write=True)
            try:
                np.copyto(dst, fresh[key])
            finally:
                dst.setflags(write=False)
        np.copyto(self._ens.amp, fresh["amp0"])
        np.copyto(self._ens.coef, fresh["coef0"])
        self.scenario = new
        self._tuned.append((self.time, name, float(value)))

    def set(self, name: str, value: float) -> None:
        """Set before the next step: an FMU variable ('instance.variable': an input nothing in the
        scenario drives, or a parameter the FMU lets be tuned; the FMU decides, a refusal is its
        error message), or a controller parameter ('agents.NAME.gamma': one of TUNABLE)."""
        if self._end is not None:
            raise SimulationError(f"the run has ended at t = {self.time:g} s")
        if name.startswith("agents."):
            return self._set_agent(name, value)
        f, slave, v = self._variable(name)
        i = self.scenario.fmus.index(f)
        if any(r.vr == v.valueReference for r, _ in self._ens.plan.in_vars[i]):
            raise SimulationError(f"'{name}' is driven by the scenario (an agent's action or a connection) at "
                                  "every step: change the scenario instead")
        if v.causality not in ("input", "parameter") or (v.causality == "parameter" and v.variability != "tunable"):
            raise SimulationError(f"'{name}' is {'a' if v.causality[0] not in 'aeiou' else 'an'} {v.causality}"
                                  f"{' (' + v.variability + ')' if v.causality == 'parameter' else ''}; only "
                                  "inputs and tunable parameters can be set while it runs")
        slave.set([v.valueReference], [float(value)], self.time)
        self._sets.append((self.time, name, float(value)))

    def agent(self, name: str) -> dict[str, float]:
        """An agent's controller state now: z, u, xi and the F it last computed."""
        names = self.scenario.agent_names
        if name not in names:
            raise SimulationError(f"no agent '{name}' (agents: {', '.join(names)})")
        j = names.index(name)
        X = self._ens.X[0 if self._end is not None else self._cur]
        # a step writes the F it computes beside the state it started from, and the new state into
        # the other buffer: the last F is in the buffer that is not current (none before the first step)
        F = self._ens.X[1 - self._cur][3, 0, j] if self._end is None and self._k > 0 else X[3, 0, j]
        return {"z": float(X[0, 0, j]), "u": float(X[1, 0, j]), "xi": float(X[2, 0, j]), "F": float(F)}

    # ----------------------------------------------------------- results --
    def finish(self):
        """Run to the stop time and return the run's RunResult (as nesc_cosim.run returns it)."""
        if self._end is None:
            self.step(self.scenario.n_steps)
        if self._result is None:
            from . import api, summary

            try:
                result = self._ens.finish(self._trace, self._samples, *self._end)
            finally:
                self.close()
            summ = summary.summarize(self.scenario, self._trace, result)
            # the NE was the scenario's (or solved at the start), not the changed plant's
            for sets, judged in ((self._sets, "judged against the NE at the start: "), (self._tuned, "")):
                if sets:
                    t, name, value = sets[0]
                    more = f" and {len(sets) - 1} more" if len(sets) > 1 else ""
                    summ = dataclasses.replace(summ, verdict_reason=(
                        f"{summ.verdict_reason}; {judged}{name} was set to {value:g} at t = {t:g} s{more} while it ran"))
            self._result = api._from_trace(self.scenario, self._trace, summ)
        return self._result

    def rows(self) -> dict[str, Any]:
        """The rows recorded so far: {"time": ..., "<field>.<agent>": ...} (the RunResult's columns)."""
        tr, n = self._trace, self._trace.rows
        out = {"time": tr.t[:n].copy()}
        for fi, f in enumerate(FIELDS):
            for j, a in enumerate(self.scenario.agent_names):
                out[f"{f}.{a}"] = tr.data[:n, 0, j, fi].copy()
        return out

    def close(self) -> None:
        """Free the FMU instances (finish does; a simulation left paused is closed here)."""
        if self._steps is not None:
            self._steps.close()
            self._steps = None
        self._ens.close()

    def __enter__(self) -> "Simulation":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
