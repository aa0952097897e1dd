"""Analyses over a model and its poses: workspace sampling and reach, the seed paper's
sensitivity indices and variance shares, accuracy design, virtual assembly, validation of
the EMJM, the whole study and its report."""
