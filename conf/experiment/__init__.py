"""Config group `experiment`: sweeps reproducing the paper's figures (`experiment=NAME`)."""
