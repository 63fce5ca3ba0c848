"""The scenario format, declared once: every table's fields with their type, default, bounds or
choices and a line of documentation. From this declaration come the structural reading of a
scenario (``scenario._Table.read``: types, bounds, defaults, "did you mean" for unknown keys), the
scenario reference in README.md (``markdown()``, kept equal by a test) and the JSON Schema that
editors use for completion and inline errors (``json_schema()``, ``nesc-cosim schema``).

What needs the FMUs (variables, causalities, connections, loops) stays code: one checker per table
in scenario.py, reading the already-typed table.

To add a field: declare it here (and, if it needs the FMUs or other tables, use it in that table's
checker); README's reference and the schema follow (``python -m nesc_cosim.declaration`` rewrites
README's reference and scenarios/scenario.schema.json).
"""

from __future__ import annotations

import dataclasses
import json
from typing import Any

REQUIRED = object()        # a field without a default
COMPUTED = object()        # a default computed from other fields (``default_doc`` says how)

ALGORITHMS = ("nesc", "frihauf", "frihauf-filtered", "gradient", "pseudogradient", "fixed-time", "newton",
              "tikhonov")
KINDS = ("cost", "payoff", "gradient")
SCHEMES = ("ordered", "jacobi", "gauss-seidel")
FMU_KINDS = ("cs", "me")
INTEGRATORS = ("exact", "rk4")
ME_INTEGRATORS = ("rk4", "cvode")


@dataclasses.dataclass(frozen=True)
class Field:
    name: str
    type: str                    # number | integer | string | boolean | table | list | ref | refs | any
    doc: str
    default: Any = REQUIRED
    default_doc: str = ""        # how a COMPUTED default is found
    positive: bool = False       # number: > 0
    nonneg: bool = False         # number: >= 0
    minimum: int | None = None   # integer: >= minimum
    maximum: int | None = None   # integer: <= maximum
    choices: tuple = ()          # string: one of these
    example: Any = None
    items: str = ""              # list: the type of its entries (for the schema), e.g. "string", "table"


@dataclasses.dataclass(frozen=True)
class Table:
    path: str                    # where it sits: "run", "fmus.NAME", "connections[]", "agents.NAME.actions[]"
    doc: str
    fields: tuple[Field, ...]
    open: str = ""               # a table of free keys: the type of their values ("any", "number", ...)

    def field(self, name: str) -> Field | None:
        return next((f for f in self.fields if f.name == name), None)


def F(name: str, type: str, doc: str, default: Any = REQUIRED, **kw) -> Field:  # noqa: N802 - a declaration helper
    return Field(name, type, doc, default, **kw)


TOP = Table("", "the scenario file itself", (
    F("title", "string", "shown in summaries, recordings and figures", COMPUTED, default_doc="the file's name"),
    F("description", "string", "free text", ""),
    F("run", "table", "[run]: time, step and scheme", {}),
    F("record", "table", "[record]: what the recording keeps", {}),
    F("analysis", "table", "[analysis]: the verdict and the summary's figures", {}),
    F("solver", "table", "[solver]: the full-information NE solver", {}),
    F("fmus", "table", "[fmus.NAME]: the FMU instances", {}),
    F("system", "table", "[system]: FMUs, connections and parameters from an SSP", COMPUTED,
      default_doc="none"),
    F("connections", "list", "[[connections]]: an FMU output (or an agent's action) feeds an FMU input", [],
      items="table"),
    F("noise", "table", "[noise]: measurement noise", {}),
    F("agents", "table", "[agents.NAME]: one extremum-seeking controller per agent"),
    F("nash", "table", "[nash]: the known NE per agent (a list for an agent with several actions); without "
                       "it the solver's is used", COMPUTED, default_doc="solved from the FMUs"),
    F("sweep", "table", "[sweep]: a Monte Carlo sweep of this scenario (nesc-cosim sweep)", {}),
))

RUN = Table("run", "time, step and the order in which FMUs are stepped", (
    F("start_time", "number", "s", 0.0),
    F("step", "number", "the communication step h, s", positive=True, example=0.01),
    F("stop_time", "number", "s; start_time plus a whole number of steps", positive=True, example=3000.0),
    F("seed", "integer", "noise seed of a single run", 0, minimum=0),
    F("scheme", "string", "ordered: instances in the order connections need; jacobi: every connection one step "
                          "late; gauss-seidel: as listed", "ordered", choices=SCHEMES),
    F("integrator", "string", "exact discretisation of the controllers, or rk4 as a cross-check", "exact",
      choices=INTEGRATORS),
    F("max_discard_retries", "integer", "a discarded step is tried again at most this often", 3, minimum=0),
    F("call_timeout", "number", "the longest one FMU call may take, s: past it the call counts as hung, the "
                                "process running it is killed and the run (a sweep's or bench's member) fails "
                                "naming the instance, the function and the time", COMPUTED, positive=True,
      default_doc="no limit"),
))

RECORD = Table("record", "what the recording keeps (the verdict and figures do not depend on it)", (
    F("path", "string", "relative to the current folder", "", default_doc="runs/<scenario>.rrd"),
    F("max_rows", "integer", "rows kept, evenly spaced (every wins)", 10_000, minimum=2),
    F("every", "integer", "one row every this many steps", COMPUTED, minimum=1,
      default_doc="from max_rows"),
    F("variables", "list", "FMU variables recorded too, 'instance.variable' (globs)", [], items="string",
      example=["market.lambda", "producer*.J"]),
))

ANALYSIS = Table("analysis", "the verdict and the summary's figures (computed in the run, every step)", (
    F("window", "number", "the summary's figures are over the last window seconds", COMPUTED, positive=True,
      default_doc="min(250, the run's length)"),
    F("tolerance", "number", "the verdict: the period-averaged u within this of the NE, per coordinate over "
                             "its scale", 0.01, positive=True),
    F("spread", "number", "also bound the window's RMS spread of u (over the scale)", COMPUTED, positive=True,
      default_doc="not judged"),
    F("scale", "any", "a coordinate's scale: a number (all), or a table per agent", COMPUTED,
      default_doc="max(|u*_i|, 1)", example={"regulator": 10.0}),
    F("nash_directions", "list", "directions of a set of NEs: the NEs are [nash] plus their span; each a table "
                                 "per agent", [], items="table", example=[{"p1": 1.0, "p3": 1.0}]),
))

SOLVER = Table("solver", "the full-information NE solver (nesc-cosim nash, and run without [nash])", (
    F("max_settle_time", "number", "the longest wait for outputs to settle, s", COMPUTED, positive=True,
      default_doc="the run's length"),
))

FMU = Table("fmus.NAME", "an FMU instance", (
    F("fmu", "string", "a plant of the library (fmus/) or a .fmu path (relative to the scenario)",
      example="Market"),
    F("build", "table", "build parameters of templated library plants", {}, example={"N": 10}),
    F("fmi_version", "integer", "library plants: build the FMI 2.0 or 3.0 FMU", 2, choices=(2, 3)),
    F("kind", "string", "run as co-simulation or model exchange", COMPUTED, choices=FMU_KINDS,
      default_doc="cs when offered"),
    F("integrator", "string", "model exchange: fixed-step RK4 (fastest; events handled at the ends of "
                              "its sub-steps) or SUNDIALS' CVODE (adaptive BDF for stiff models, state events "
                              "located by root finding, time events hit exactly)", "rk4", choices=ME_INTEGRATORS),
    F("substeps", "integer", "model exchange with RK4: sub-steps per communication step", 4, minimum=1,
      maximum=100_000),
    F("tolerance", "number", "model exchange with CVODE: the relative tolerance (the absolute one is it times "
                             "each state's nominal)", 1e-6, positive=True),
    F("logging", "boolean", "print the FMU's log messages as they arrive", False),
    F("parameters", "table", "parameter values by name", {}),
    F("inputs", "table", "inputs held at a constant value", {}),
    F("table", "table", "inputs fed over time from a table (CSV or Parquet: a 'time' column and a column per input)",
      COMPUTED, default_doc="none", example={"file": "price.csv", "interpolation": "hold"}),
), )

TABLE_INPUT = Table("fmus.NAME.table", "inputs fed over time from a table (fmpy's input convention): a column "
                                       "'time' (s, non-decreasing) and one column per input of the FMU, named as "
                                       "the input; before the first and after the last time the end values hold", (
    F("file", "string", "a .csv or .parquet file, relative to the scenario", example="price.csv"),
    F("interpolation", "string", "linear between the rows, or each row held until the next", "linear",
      choices=("linear", "hold")),
))

SYSTEM = Table("system", "the FMUs, connections and parameters of an SSP", (
    F("ssp", "string", "an .ssp file, or a folder holding SystemStructure.ssd", example="ssp/fixed_demand"),
    F("parameter_set", "string", "a parameter set (.ssv) of the SSP", ""),
    F("parameters", "table", "single values: 'component.variable' = value", {}),
    F("resources", "table", "FMUs the SSD names, built from fmus/", {}),
    F("allow_outside", "boolean", "allow components outside the SSP", False),
))

CONNECTION = Table("connections[]", "an FMU output feeds an FMU input", (
    F("from", "string", "'instance.output', or 'agents.NAME.u' / 'agents.NAME.applied'", example="relay.y"),
    F("to", "string", "'instance.input'", example="game.u1"),
))

NOISE = Table("noise", "Gaussian noise on the measurements, one sample per step", (
    F("sigma", "number", "its standard deviation for every ESC agent", 0.0, nonneg=True),
    F("agents", "list", "only these agents", COMPUTED, items="string", default_doc="every ESC agent"),
))

A_FIELD = F("a", "number", "dither amplitude (> 0; none for the gradient algorithm)", COMPUTED,
            default_doc="required for ESC agents")
_ACTION = (
    F("drives", "refs", "an FMU input 'instance.variable', or a list (all get the same action)",
      example="game.u1"),
    F("kappa", "number", "dither frequency, Hz, distinct per agent (> 0; none for the gradient algorithm)",
      COMPUTED, default_doc="required for ESC agents"),
    F("phase", "number", "the dither's phase at the start, radians: u + a cos(2 pi kappa t + phase)", 0.0),
    F("demod_phase", "number", "the phase lag, radians, the measurement is demodulated with: F = c y "
                               "cos(2 pi kappa t + phase - demod_phase) (a dynamic plant's lag at the dither "
                               "frequency, as tune measures it; Krstic & Wang's demodulation phase)", 0.0),
    F("u0", "number", "initial action", 0.0),
    F("z0", "number", "initial z (newton: the initial inverse-Hessian estimate, > 0)", COMPUTED,
      default_doc="u0; 1 for newton"),
    F("xi0", "number", "initial xi", 0.0),
    F("u_min", "number", "lower bound on the action", COMPUTED, default_doc="none"),
    F("u_max", "number", "upper bound on the action", COMPUTED, default_doc="none"),
)

AGENT = Table("agents.NAME", "one extremum-seeking controller", (
    F("algorithm", "string", "the update law (nesc_cosim/controllers.py)", choices=ALGORITHMS),
    F("measures", "ref", "the FMU output it measures, 'instance.variable'", example="game.J1"),
    F("kind", "string", "cost (minimised), payoff (maximised) or gradient (dJ_i/du_i measured, no dither: "
                        "the algorithm's full-information counterpart)", COMPUTED, choices=KINDS,
      default_doc="gradient for gradient and pseudogradient, else cost"),
    A_FIELD,
    F("gamma", "number", "the controller's gain", positive=True, example=0.1),
    F("epsilon", "number", "the time-scale ratio of u and z to xi", 1.0, positive=True),
    F("gain", "number", "a multiplier of the demodulated estimate", 1.0, positive=True),
    F("noise_sigma", "number", "this agent's measurement noise", COMPUTED, nonneg=True,
      default_doc="from [noise]"),
    F("washout", "number", "corner frequency (Hz) of a high-pass filter on the measurement", 0.0, nonneg=True),
    F("cost", "ref", "the FMU output that is this agent's cost (minimised), for its regret over the run, "
                     "the integral of cost(t) - cost at the NE (an agent that measures a gradient has no regret "
                     "without it)", COMPUTED, default_doc="measures, where it measures a cost"),
    F("payoff", "ref", "the same for an agent that maximises a payoff (its regret: payoff at the NE - payoff(t), "
                       "integrated)", COMPUTED, default_doc="measures, where it measures a payoff"),
    F("delay", "number", "a measurement delay, s: the controller is fed the measurement taken delay seconds before "
                         "(noise included), demodulated against its dither now; the first measurement until "
                         "start_time + delay. A whole number of communication steps", 0.0, nonneg=True),
    F("reg", "number", "tikhonov: the regularisation weight delta0 of delta(t) = delta0 / sqrt(1 + t / reg_time), "
                       "in the units of F per unit of u", 0.1, positive=True),
    F("reg_time", "number", "tikhonov: the time constant of delta(t)'s decay, s", 100.0, positive=True),
    F("actions", "list", "several actions, each with its own dither: a list of tables", COMPUTED, items="table",
      default_doc="one action"),
) + (dataclasses.replace(_ACTION[0], default=COMPUTED, default_doc="required unless actions"),) + _ACTION[1:])

ACTION = Table("agents.NAME.actions[]", "one action of an agent with several (a: its own dither amplitude, "
                                        "default the agent's)", (A_FIELD,) + _ACTION)

NASH = Table("nash", "the known NE: agent = value (a list for an agent with several actions)", (), open="any")

SWEEP = Table("sweep", "a Monte Carlo sweep (nesc-cosim sweep)", (
    F("runs", "integer", "members per grid point", 10, minimum=1),
    F("seed", "integer", "the sweep's seed (members' seeds derive from it)", 0, minimum=0),
    F("chunk", "integer", "members per lockstep ensemble", 25, minimum=1),
    F("quantity", "string", "the agent whose samples are histogrammed", COMPUTED, default_doc="the last agent"),
    F("label", "string", "how figures name it", COMPUTED, default_doc="quantity"),
    F("sample_every", "number", "sampling interval of the histograms, s", 1.0, positive=True),
    F("window", "number", "the sampled window, s", COMPUTED, positive=True, default_doc="analysis.window"),
    F("bin_width", "number", "histogram bin width", 0.05, positive=True),
    F("grid", "table", "field = [values]: the grid of points", {}, example={"noise.sigma": [250.0, 500.0]}),
    F("draw", "table", "what each member's seed draws besides its noise: u0_spread = w (each action's "
                       "u0 + U(-w, w) max(1, |u0|, |u*|), u* from [nash]), kappa_spread = s (each dither's "
                       "kappa (1 + U(-s, s)), redrawn until no two coincide or relate harmonically), "
                       "phase = true (each dither's phase U(0, 2 pi))", {},
      example={"u0_spread": 0.5, "phase": True}),
))

TABLES = (TOP, RUN, RECORD, ANALYSIS, SOLVER, FMU, TABLE_INPUT, SYSTEM, CONNECTION, NOISE, AGENT, ACTION, NASH, SWEEP)
BY_PATH = {t.path: t for t in TABLES}


# ---------------------------------------------------------------- the schema --

def _field_schema(f: Field) -> dict:
    base: dict[str, Any]
    if f.type == "number":
        base = {"type": "number"}
        if f.positive:
            base["exclusiveMinimum"] = 0
        elif f.nonneg:
            base["minimum"] = 0
    elif f.type == "integer":
        base = {"type": "integer"} if not f.choices else {"enum": list(f.choices)}
        if f.minimum is not None:
            base["minimum"] = f.minimum
        if f.maximum is not None:
            base["maximum"] = f.maximum
    elif f.type == "string":
        base = {"type": "string"} if not f.choices else {"enum": list(f.choices)}
    elif f.type == "boolean":
        base = {"type": "boolean"}
    elif f.type == "table":
        base = {"type": "object"}
    elif f.type == "list":
        base = {"type": "array"}
        if f.items:
            base["items"] = {"type": {"table": "object"}.get(f.items, f.items)}
    elif f.type == "ref":
        base = {"type": "string", "pattern": r"^[^.]+\..+$"}
    elif f.type == "refs":
        one = {"type": "string", "pattern": r"^[^.]+\..+$"}
        base = {"anyOf": [one, {"type": "array", "items": one, "minItems": 1}]}
    else:
        base = {}
    base["description"] = f.doc
    if f.default is not REQUIRED and f.default is not COMPUTED:
        base["default"] = f.default
    return base


def table_schema(t: Table, sub: dict | None = None) -> dict:
    """A table's JSON Schema; ``sub`` replaces the schema of some of its fields (nested tables)."""
    sub = sub or {}
    props = {f.name: sub.get(f.name, _field_schema(f)) for f in t.fields}
    out: dict[str, Any] = {"type": "object", "description": t.doc, "properties": props}
    req = [f.name for f in t.fields if f.default is REQUIRED]
    if req:
        out["required"] = req
    out["additionalProperties"] = {} if t.open == "any" else False
    return out


def json_schema(tables: dict[str, Table] | None = None) -> dict:
    """The JSON Schema of a scenario (draft 2020-12), for editors and validators."""
    T = dict(BY_PATH if tables is None else tables)

    def named(t: Table, inner: dict) -> dict:
        return {"type": "object", "description": t.doc, "additionalProperties": inner}

    action = table_schema(T["agents.NAME.actions[]"])
    agent = table_schema(T["agents.NAME"], {"actions": {"type": "array", "items": action, "minItems": 1,
                                                        "description": T["agents.NAME"].field("actions").doc}})
    agent.pop("required", None)            # drives and kappa go into each action of a vector agent
    agent["required"] = ["algorithm", "measures", "gamma"]
    fmu = table_schema(T["fmus.NAME"], {"table": table_schema(T["fmus.NAME.table"])})
    subs = {name: table_schema(T[name]) for name in ("run", "record", "analysis", "solver", "system", "noise", "sweep")}
    subs.update({
        "fmus": named(T["fmus.NAME"], fmu),
        "agents": named(T["agents.NAME"], agent),
        "connections": {"type": "array", "items": table_schema(T["connections[]"]),
                        "description": T[""].field("connections").doc},
        "nash": {"type": "object", "description": T["nash"].doc,
                 "additionalProperties": {"anyOf": [{"type": "number"},
                                                    {"type": "array", "items": {"type": "number"}}]}},
    })
    top = table_schema(T[""], subs)
    top["required"] = ["run", "agents"]
    top["properties"]["run"]["required"] = ["step", "stop_time"]
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": "nesc-cosim scenario", **top}


# ---------------------------------------------------------------- the docs --

def _cell(text: str) -> str:
    """Text for a markdown table cell."""
    return text.replace("|", "\\|").replace("<", "&lt;")      # (a lone ">" is harmless)


def _default_text(f: Field) -> str:
    if f.default is REQUIRED:
        return "**required**"
    if f.default is COMPUTED:
        return _cell(f.default_doc)
    if f.default in ({}, []):
        return "-"
    if f.default == "" and f.default_doc:
        return _cell(f.default_doc)
    return f"`{json.dumps(f.default)}`"


def _type_text(f: Field) -> str:
    if f.choices:
        return " | ".join(json.dumps(c) for c in f.choices)
    extra = []
    if f.positive:
        extra.append("> 0")
    if f.nonneg:
        extra.append(">= 0")
    if f.minimum is not None:
        extra.append(f">= {f.minimum}")
    if f.maximum is not None:
        extra.append(f"<= {f.maximum}")
    name = {"ref": "'instance.variable'", "refs": "'instance.variable' or a list", "list": "array",
            "any": "number or table"}.get(f.type, f.type)
    return name + (f" ({', '.join(extra)})" if extra else "")


def markdown(tables: tuple[Table, ...] | None = None) -> str:
    """README's scenario reference: a table of fields per scenario table."""
    out = []
    for t in TABLES if tables is None else tables:
        head = "the top level" if not t.path else f"`[{t.path}]`" if not t.path.endswith("[]") else f"`[[{t.path[:-2]}]]`"
        out.append(f"**{head}**: {_cell(t.doc)}" + (" (any keys)" if t.open else ""))
        if t.fields:
            out.append("")
            out.append("| field | type | default | what |")
            out.append("|---|---|---|---|")
            for f in t.fields:
                out.append(f"| `{f.name}` | {_cell(_type_text(f))} | {_default_text(f)} | "
                           f"{_cell(f.doc)} |")
        out.append("")
    return "\n".join(out).rstrip() + "\n"


BEGIN, END = "<!-- scenario reference: generated by python -m nesc_cosim.declaration -->", "<!-- end of the scenario reference -->"


def readme_with_reference(text: str) -> str:
    """README.md's text with its scenario reference made anew from the declaration."""
    a, b = text.index(BEGIN) + len(BEGIN), text.index(END)
    return text[:a] + "\n" + markdown() + text[b:]


if __name__ == "__main__":      # rewrite README's reference and the shipped schema
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    readme = root / "README.md"
    readme.write_text(readme_with_reference(readme.read_text()))
    (root / "scenarios" / "scenario.schema.json").write_text(json.dumps(json_schema(), indent=1) + "\n")
    print("wrote README.md's scenario reference and scenarios/scenario.schema.json")
