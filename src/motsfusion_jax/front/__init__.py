"""Layer 3: the front (command line; later configuration, pictures, experiments)."""
