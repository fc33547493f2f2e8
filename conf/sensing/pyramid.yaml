# Pyramid field-of-view sensing (model §2): 12 one-hot readings per action.
kind: pyramid           # pyramid (model §2) | region (model §11, sensing=region) | an importable
                        # module with make(spec, grid, visibility=None) -> Sensor (nats_jax.sensing);
                        # a sensor's own keys sit beside kind (region: sides, shapes)
