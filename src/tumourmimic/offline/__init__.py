"""Learning from recorded trials, for rigs whose loops run on a real-time target.

The target (dSPACE, Speedgoat, TwinCAT, NI ...) runs the loops; the host plans the motion
(:mod:`~tumourmimic.offline.plan`), and between trials learns one step from the recorded
trial (:mod:`~tumourmimic.offline.learn`) with the same learner as ``tumourmimic run``.
Everything lives in one plan directory; see ``docs/target-integration.md``.
"""
