"""Every input limit, in one place (docs/limits.md; README "Limits and file policy").

Each limit is checked before anything is allocated or run; going over one is bad input
(exit code 2, one line naming the key). ``rmpc list`` and the docs read these values.
"""

from __future__ import annotations

#: Largest spec file read (bytes). Checked on the file's size before reading, and the read
#: itself stops at this many bytes plus one.
MAX_SPEC_BYTES = 1 << 20

#: Largest data file a spec names (``reference.file`` of ``waypoints``), bytes: some 200,000
#: points of ordinary precision.
MAX_DATA_FILE_BYTES = 4 << 20

#: Longest CSV field accepted in a data file (characters; a coordinate needs a few dozen).
MAX_CSV_FIELD_CHARS = 1000

#: Most YAML nodes in a spec, counted with every alias expanded (stops alias bombs).
MAX_YAML_NODES = 100_000

#: Deepest nesting of YAML mappings and sequences in a spec, aliases expanded.
MAX_YAML_DEPTH = 50

#: Most control steps in one run: ``round(duration / ts)``.
MAX_STEPS = 1_000_000

#: Largest magnitude of any real number in a spec (SI units: m, s, rad, m/s, weights): far
#: beyond any vehicle, and small enough that squares and sums over MAX_STEPS stay finite.
MAX_MAGNITUDE = 1e6

#: Smallest value of a strictly positive real key (lengths, speed, ts, scales): smaller ones
#: divide the model into overflow.
MIN_POSITIVE = 1e-6

#: Most points in one sweep grid, unless ``rmpc sweep --max-runs N`` raises it.
MAX_SWEEP_RUNS = 10_000

#: Longest experiment ``name`` (characters): it names a folder, with a run id appended.
MAX_NAME_CHARS = 100

#: Longest value echoed in a message (characters); longer ones end with an ellipsis.
MAX_ECHO_CHARS = 80

#: Folders under which no file is ever read (kernel pseudo-files and devices).
FORBIDDEN_ROOTS = ("/proc", "/sys", "/dev")

#: Name -> (value, what it bounds), for ``rmpc list`` and the docs.
TABLE: dict[str, tuple[object, str]] = {
    "MAX_SPEC_BYTES": (MAX_SPEC_BYTES, "spec file size [bytes]"),
    "MAX_DATA_FILE_BYTES": (MAX_DATA_FILE_BYTES, "reference.file size [bytes]"),
    "MAX_CSV_FIELD_CHARS": (MAX_CSV_FIELD_CHARS, "one CSV field of reference.file [chars]"),
    "MAX_YAML_NODES": (MAX_YAML_NODES, "YAML nodes in a spec, aliases expanded"),
    "MAX_YAML_DEPTH": (MAX_YAML_DEPTH, "YAML nesting depth, aliases expanded"),
    "MAX_STEPS": (MAX_STEPS, "control steps per run, round(duration / ts)"),
    "MAX_MAGNITUDE": (MAX_MAGNITUDE, "|value| of any real number in a spec"),
    "MIN_POSITIVE": (MIN_POSITIVE, "smallest value of a key that must be > 0 (tolerances aside)"),
    "MAX_SWEEP_RUNS": (MAX_SWEEP_RUNS, "points per sweep grid (rmpc sweep --max-runs raises it)"),
    "MAX_NAME_CHARS": (MAX_NAME_CHARS, "length of name [chars]"),
    "MAX_ECHO_CHARS": (MAX_ECHO_CHARS, "longest value echoed in a message [chars]"),
}
