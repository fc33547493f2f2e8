# Depth bands (model §2): slot row b has noise variance sigma2 * band_scale[b].
model: one_sided        # one_sided (clipped, detector-like) | gaussian
sigma2: 0.005           # band-0 noise variance
band_scale: [1.0, 4.0, 9.0]  # per-band variance multipliers
samples: null           # a CSV of (distance, confidence) samples replaces sigma2/band_scale
detect_threshold: null  # readings y <= this are reported as 0 (model §13); null = off
