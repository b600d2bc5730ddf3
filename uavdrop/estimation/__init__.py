"""estimation stage."""
