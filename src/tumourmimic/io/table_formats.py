"""The file formats of a signal table (:mod:`tumourmimic.io.recordings`) and their suffixes.

Apart from the readers and writers, which need h5py and scipy, so that the command line can
offer the choice without importing them.
"""

from __future__ import annotations

#: Formats of a signal table, as ``--format`` takes them.
FORMATS = ("mat", "mat73", "dspace", "csv", "h5")
#: File suffix of each format.
SUFFIX = {"mat": ".mat", "mat73": ".mat", "dspace": ".mat", "csv": ".csv", "h5": ".h5"}
