"""The operator console in the browser (``tumourmimic console``, optional extra ``console``).

``app`` builds the pages (NiceGUI), ``worker`` runs the closed loop in its own process with
live data out and commands in, ``pacing`` paces the simulated run to the wall clock,
``motion_check`` is the motion page's feasibility check and ``access`` the token guard.
"""
