"""Commissioning: record a documented sequence of experiments on a rig, fit its parameters.

:mod:`~tumourmimic.commission.experiments` runs the experiments through the generic plant
interface (the digital twin by default) and records them; :mod:`~tumourmimic.commission.calibrate`
fits the physical parameters of the twin's model to the records and writes a rig TOML.
"""
