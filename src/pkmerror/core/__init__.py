"""pkmerror.core."""
