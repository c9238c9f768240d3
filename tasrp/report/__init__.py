"""Statistics, the paper's published numbers, and table / figure rendering (SPEC §6-7).

Everything here takes pandas DataFrames in the long formats documented in
docs/reports.md, so the results database only has to produce those frames.
"""
