# BinTS (model §5): Bernoulli prior k/M (knows k), Thompson sample, minimum expected
# misclassifications of the MAP estimate; MAP estimate.
name: bints
