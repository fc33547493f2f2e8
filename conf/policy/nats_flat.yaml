# NATS with a noise-unaware belief (model §5): every band weighted with band-0
# variance while the world keeps depth-aware noise.
name: nats_flat
