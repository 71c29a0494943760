"""The ``pocore`` command and the tools behind it: bitstream builds, formal checks, the contact
demo and sweep, and the benchmarks (:mod:`.bench`)."""
