# Depth-aware noise fitted from (distance, confidence) samples of true objects
# (model §7): a monotone variance curve var(d) fitted by maximum likelihood of the
# one-sided Gaussian (nats_jax.noise_model), evaluated at each row's distance times
# grid.cell_size. It drives both the world's noise and the belief's band variances.
# The run folder gets noise_fit.png (the fit over the samples).
model: one_sided
samples: data/detector_samples.csv   # relative to the working folder or the repository
sigma2: null       # from the fit
band_scale: null   # from the fit
