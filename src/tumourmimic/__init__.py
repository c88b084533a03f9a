"""tumourmimic: a toolkit for a pneumatically actuated 3-axis lung-tumour mimic.

Packages, in the order data flows through them:

- :mod:`tumourmimic.motion`     breathing models, trace import, resampling, feasibility
- :mod:`tumourmimic.rig`        rig parameters (TOML) and kinematics T1, T2
- :mod:`tumourmimic.twin`       the digital twin: the physical "truth" of the rig
- :mod:`tumourmimic.control`    discrete-time cascaded controller (never imports twin)
- :mod:`tumourmimic.learning`   iterative learning control (never imports twin)
- :mod:`tumourmimic.experiment` wires motion -> controller <-> twin, runs trials
- :mod:`tumourmimic.io`         results and learned-correction files
- :mod:`tumourmimic.report`     metrics, tables, plots

Units are SI inside (m, s, kg, Pa, K); the user sees mm, s and bar.
"""

__version__ = "0.1.0"
