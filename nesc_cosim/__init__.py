"""nesc-cosim: a co-simulation testbed for payoff-based Nash equilibrium seeking.

Plants are FMUs (FMI 2.0 and 3.0, co-simulation and model exchange; ``fmus/``,
loaded with fmpy); a fixed-step master steps them with one extremum-seeking
controller per agent; scenarios (TOML) wire it all; runs write rerun recordings.

From Python: ``nesc_cosim.load``, ``nesc_cosim.run``, ``nesc_cosim.read`` and
``nesc_cosim.export`` (see nesc_cosim/api.py); imported when first used, so that
the command line stays quick.
"""

__version__ = "0.1.0"
__all__ = ["load", "run", "read", "export", "RunResult", "__version__"]


def __getattr__(name: str):
    if name in ("load", "run", "read", "export", "RunResult"):
        from . import api

        return getattr(api, name)
    raise AttributeError(f"module 'nesc_cosim' has no attribute {name!r}")
