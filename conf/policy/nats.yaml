# Noise-Aware Thompson Sampling (model §3-4): SBL belief, Thompson sample,
# exact expected posterior error of every field-of-view action.
name: nats
