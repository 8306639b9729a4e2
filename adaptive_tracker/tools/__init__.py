"""Commands on top of everything: the live demo, the benchmark, the loop observer."""
