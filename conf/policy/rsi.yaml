# RSI (model §5; Ma, Garnett, Schneider 2017, per agent): one-target posterior,
# closed-form information gain of a view, declare a target at pi > 0.95, up to k.
name: rsi
