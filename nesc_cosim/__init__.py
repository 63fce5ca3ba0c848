"""nesc-cosim: a co-simulation testbed for payoff-based Nash equilibrium seeking.

Plants are FMUs (FMI 2.0 and 3.0, co-simulation and model exchange; ``fmus/``,
loaded with fmpy); a fixed-step master steps them with one extremum-seeking
controller per agent; scenarios (TOML) wire it all; runs write rerun recordings.

From Python: ``nesc_cosim.load``, ``nesc_cosim.run``, ``nesc_cosim.read`` and
``nesc_cosim.export`` (see nesc_cosim/api.py), ``nesc_cosim.sweep(...)`` (a Monte Carlo sweep,
its members table back), ``nesc_cosim.session`` / ``nesc_cosim.Simulation`` to step a
co-simulation (nesc_cosim/stepping.py), and the modules (``nesc_cosim.sweep.spec_from``,
``nesc_cosim.bench``, ...); imported when first used, so that the command line stays quick.
"""

__version__ = "0.1.0"
__all__ = ["load", "run", "read", "export", "sweep", "RunResult", "MembersTable", "session", "Simulation",
           "__version__"]
MODULES = ("api", "advice", "bench", "figures", "master", "metrics", "nash", "plant", "problems", "recording",
           "scenario", "ssp", "stepping", "summary", "sweep")


def __getattr__(name: str):
    if name in ("load", "run", "read", "export", "RunResult", "MembersTable", "SweepError", "read_members"):
        from . import api

        return getattr(api, name)
    if name in ("session", "Simulation", "SimulationError"):
        from . import stepping

        return getattr(stepping, name)
    if name in MODULES:     # nesc_cosim.sweep without an import of its own
        import importlib

        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module 'nesc_cosim' has no attribute {name!r}")
