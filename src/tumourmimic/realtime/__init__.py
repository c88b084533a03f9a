"""Real time: the rig's UDP I/O protocol, the twin as an I/O box, the wall-clock loop.

- :mod:`~tumourmimic.realtime.protocol`: frame layouts, encoders, never-raising decoders.
- :mod:`~tumourmimic.realtime.box`: the twin behind the protocol (``tumourmimic twin serve``);
  plant side only.
- :mod:`~tumourmimic.realtime.scheduler`: hybrid sleep/busy-wait pacing, core and priority.
- :mod:`~tumourmimic.realtime.loop`: the controller and supervisor on the wall clock against
  a remote box, with the interface of the offline closed loop (``tumourmimic run --io``).
"""
