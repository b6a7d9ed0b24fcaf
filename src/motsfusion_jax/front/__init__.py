"""The top layer: the command line (`cli`), its executors (worker processes, Ray), the demo and the pictures."""
