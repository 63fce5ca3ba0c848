"""nesc-cosim: a co-simulation testbed for payoff-based Nash equilibrium seeking.

Plants are FMI 2.0 co-simulation FMUs (``fmus/``, run by fmpy); a fixed-step
master steps them with one extremum-seeking controller per agent; scenarios
(TOML) wire it all; runs write rerun recordings.
"""

__version__ = "0.1.0"
