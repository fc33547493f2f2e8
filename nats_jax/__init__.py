"""nats_jax: JAX-accelerated batch simulator for multi-agent active search."""

__version__ = "0.1.0"
