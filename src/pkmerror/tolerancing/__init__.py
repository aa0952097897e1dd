"""pkmerror.tolerancing.allocation."""
