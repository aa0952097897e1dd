"""pkmerror.analysis."""
