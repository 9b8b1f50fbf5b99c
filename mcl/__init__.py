"""mcl stage."""
