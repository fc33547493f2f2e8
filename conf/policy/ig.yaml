# IG (model §5): deterministic information-greedy, argmax sum 0.5 log(1 + V/s) over
# the view; SBL belief and estimate.
name: ig
